# The two commands of the README. Each sets up .venv on first use (tools/bootstrap.sh), then runs.
.PHONY: demo test setup bench

demo: setup
	.venv/bin/radar-bias demo --config config/novosibirsk.yaml

# The suite on TEST_JOBS processes (pytest-xdist; each its own ROS domain, test/conftest.py): its
# time is mostly node processes waiting on DDS. Tests marked serial (timing-sensitive) run after, alone.
TEST_JOBS ?= 4

test: setup
	.venv/bin/python -m pytest test -n $(TEST_JOBS) --dist worksteal -m "not serial"
	.venv/bin/python -m pytest test -m serial

setup:
	@bash tools/bootstrap.sh

bench: setup
	for b in bench/bench_*.py; do echo "== $$b"; .venv/bin/python $$b || exit 1; done
