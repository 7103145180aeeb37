"""Run a piece of Python in a fresh interpreter with a given thread count (OpenMP, OpenBLAS, MKL),
for the tests that the same input gives the same bits on every machine."""

import os
import subprocess
import sys

from cgvu import paths


def output_with_threads(code: str, n: int, *args: str) -> str:
    """The last line ``code`` prints, run as ``python -c code args`` under ``n`` threads."""
    env = {**os.environ, "OMP_NUM_THREADS": str(n), "OPENBLAS_NUM_THREADS": str(n), "MKL_NUM_THREADS": str(n)}
    out = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, cwd=paths.REPO_ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip().splitlines()[-1]
