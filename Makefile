# The two commands of the README: `make run` (the main job) and `make test` (the tests).
.PHONY: setup run test bench

setup:
	@bash scripts/setup.sh

run: setup
	.venv/bin/multicup console --scene generated:boxes

test:
	@MULTICUP_BROWSER=1 bash scripts/setup.sh
	.venv/bin/ruff check .
	.venv/bin/ruff format --check .
	.venv/bin/mypy
	NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict -q
	.venv/bin/python -m pytest -q

bench: setup
	.venv/bin/python bench/plan_bench.py
	.venv/bin/python bench/bridge_bench.py
