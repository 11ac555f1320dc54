.PHONY: install test lint bench docs-images

install:
	pip install torch==2.13.0
	pip install -e ".[dev]"

test:
	python -m pytest -n 2

lint:
	ruff check .
	ruff format --check .
	mypy

bench:
	marl-ribppo bench env

docs-images:
	marl-ribppo plot risk-field --out docs/img/risk_field.png
