# The two set-up commands of the README. Both create .venv (scripts/bootstrap.sh) when missing.
.PHONY: demo test lint bench venv

venv:
	@bash scripts/bootstrap.sh

demo: venv
	.venv/bin/twin up --duration 30 --record recordings/twin.rrd

test: venv
	.venv/bin/ruff check .
	.venv/bin/python -m pytest -q

lint: venv
	.venv/bin/ruff check .

bench: venv
	.venv/bin/python benchmarks/bench_physics.py
	.venv/bin/python benchmarks/bench_inference.py
	.venv/bin/python benchmarks/bench_live.py --duration 60
