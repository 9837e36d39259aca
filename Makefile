# The two commands of the README's quick start are `make demo` and `make test`; each sets
# up what it needs by itself (scripts/setup.sh is idempotent and quick when nothing changed).
.PHONY: setup demo test lint typecheck unit bench bench-renderer bench-training bench-profile bench-negotiation bench-server clean

VENV := .venv/bin

setup:
	@scripts/setup.sh

demo: setup
	@$(VENV)/nerfhub demo

test:
	@scripts/setup.sh --browser
	$(VENV)/ruff check .
	scripts/typecheck.sh
	$(VENV)/pytest

lint:
	$(VENV)/ruff check .
	$(VENV)/ruff format --check .

typecheck:
	scripts/typecheck.sh

unit:
	$(VENV)/pytest -m "not slow and not browser"

bench-renderer: setup
	$(VENV)/python benchmarks/bench_renderer.py

bench-training: setup
	$(VENV)/python benchmarks/bench_training.py

bench-profile: setup
	$(VENV)/python benchmarks/bench_profile.py --runs benchmarks/runs

bench-negotiation: setup
	$(VENV)/python benchmarks/bench_negotiation.py

bench-server: setup
	scripts/bench-setup.sh
	$(VENV)/python benchmarks/bench_server.py

bench: bench-renderer bench-training bench-profile bench-negotiation bench-server

clean:
	rm -rf .venv client/node_modules .pytest_cache .mypy_cache .ruff_cache
