# Developer shortcuts; CI runs .ci/run.
.PHONY: test test-all lint format type docs benchmark

test:
	python -m pytest -n 2 -q

test-all:
	python -m pytest -n 2 -q -m ""

lint:
	ruff check sb3_meta tests benchmarks

format:
	ruff format sb3_meta tests benchmarks
	ruff check --fix sb3_meta tests benchmarks

type:
	mypy sb3_meta

docs:
	mkdocs build --strict

benchmark:
	python benchmarks/speed/envs.py
