# The two set-up commands of the README. Both create .venv (scripts/bootstrap.sh) when missing.
.PHONY: demo test lint bench venv

venv:
	@bash scripts/bootstrap.sh

demo: venv
	.venv/bin/twin simulate --rollers 15 --load 13000 --profile paper --out recordings/paper_Z15_F13000.npz
	.venv/bin/twin static --rollers 15 --load 13000

test: venv
	.venv/bin/ruff check .
	.venv/bin/python -m pytest -q

lint: venv
	.venv/bin/ruff check .

bench: venv
	.venv/bin/python benchmarks/bench_physics.py
