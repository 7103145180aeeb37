# The two commands of the README:
#   make app   set up (.venv, Debian packages) and launch the app on the shipped default model
#   make test  set up and run the whole test suite
# Also: make test-fast (the fast tier, no data, browser or Blender: under a minute), make lint.
# The fast tier runs on both cores (pytest-xdist; worksteal: a worker that runs out of tests takes
# some of the other's: 43-49 s against loadfile's 70 s on 2 cores), each worker on one OpenMP/BLAS
# thread, so that two workers do not run four compute threads on two cores (the tests of thread
# counts set their own in their subprocesses and fixtures). The slow tier runs serially after it,
# so its session fixtures (the tiny corpus and model, the unpacked SeG cache) are built once and
# its app servers, browser and Blender runs keep the machine to themselves. Together they are the
# whole suite.
FAST_TIER = OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 .venv/bin/python -m pytest -q -m "not slow" -n 2 --dist worksteal
.PHONY: setup app test test-fast lint bench
setup:
	bash scripts/setup.sh
app: setup
	.venv/bin/python app.py
test: setup lint
	$(FAST_TIER)
	.venv/bin/python -m pytest -q -m slow
test-fast: setup lint
	$(FAST_TIER)
lint: setup
	.venv/bin/ruff check cgvu tests app.py scripts
	.venv/bin/ruff format --check cgvu tests app.py scripts
bench: setup
	.venv/bin/python -m cgvu bench
