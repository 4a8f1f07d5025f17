# The two commands of the README. Each sets up .venv on first use (tools/bootstrap.sh), then runs.
.PHONY: demo test setup bench

demo: setup
	.venv/bin/radar-bias demo --config config/novosibirsk.yaml

test: setup
	.venv/bin/python -m pytest test

setup:
	@bash tools/bootstrap.sh

bench: setup
	for b in bench/bench_*.py; do echo "== $$b"; .venv/bin/python $$b || exit 1; done
