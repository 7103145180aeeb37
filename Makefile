# The two commands of the README:
#   make app   set up (.venv, Debian packages) and launch the app on the shipped default model
#   make test  set up and run the whole test suite
.PHONY: setup app test lint bench
setup:
	bash scripts/setup.sh
app: setup
	.venv/bin/python app.py
test: setup lint
	.venv/bin/python -m pytest -q
lint: setup
	.venv/bin/ruff check cgvu tests app.py scripts
bench: setup
	.venv/bin/python -m cgvu bench
