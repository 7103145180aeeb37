import os
import sys

from cgvu.cli import main

if __name__ == "__main__":  # guarded: worker processes started with "spawn" re-import this module
    code = main()
    # A finished command skips the interpreter's teardown (about half a second of freeing torch and
    # numpy objects). Every output is written, closed and moved into place
    # by then (atomic writes), worker pools are shut down by their with-blocks, and the streams are
    # flushed here; exceptions still go through Python's normal exit with a traceback.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
