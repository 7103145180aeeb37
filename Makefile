# The two commands of the README:
#   make app   set up (.venv, Debian packages) and launch the app on the shipped default model
#   make test  set up and run the whole test suite
# Also: make test-fast (the fast tier, no data, browser or Blender: under a minute), make lint.
.PHONY: setup app test test-fast lint bench
setup:
	bash scripts/setup.sh
app: setup
	.venv/bin/python app.py
test: setup lint
	.venv/bin/python -m pytest -q
test-fast: setup lint
	.venv/bin/python -m pytest -q -m "not slow"
lint: setup
	.venv/bin/ruff check cgvu tests app.py scripts
	.venv/bin/ruff format --check cgvu tests app.py scripts
bench: setup
	.venv/bin/python -m cgvu bench
