# The two commands of the README's quick start are `make demo` and `make test`; each sets
# up what it needs by itself (scripts/setup.sh is idempotent and quick when nothing changed).
.PHONY: setup demo test lint typecheck unit bench bench-all bench-stores bench-renderer bench-training bench-texels bench-search bench-field bench-profile bench-negotiation bench-server bench-e2e clean

VENV := .venv/bin

setup:
	@scripts/setup.sh

demo: setup
	@$(VENV)/nerfhub demo

# two pytest workers (pytest-xdist), each test file on one of them (its module fixtures, the
# browser among them, are built once); PYTEST_WORKERS=0 runs the suite in this process
PYTEST_WORKERS ?= 2

test:
	@scripts/setup.sh --browser
	$(VENV)/ruff check .
	scripts/typecheck.sh
	$(VENV)/pytest -n $(PYTEST_WORKERS) --dist loadfile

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

bench-texels: setup
	$(VENV)/python benchmarks/bench_texels.py

# one width's cold NSGA-II search under cProfile, on a scene `make bench` trained
SCENE ?= fern
bench-search: setup
	$(VENV)/python benchmarks/bench_search.py --store benchmarks/stores/$(SCENE) --name $(SCENE)

bench-field: setup
	$(VENV)/python benchmarks/bench_field.py --scene lego --compare adam
	$(VENV)/python benchmarks/bench_field.py --scene fern --compare spacing --coarse-steps 150 --fine-steps 400

bench-profile: setup
	$(VENV)/python benchmarks/bench_profile.py --runs benchmarks/runs

bench-negotiation: setup
	$(VENV)/python benchmarks/bench_negotiation.py

bench-server: setup
	scripts/bench-setup.sh
	$(VENV)/python benchmarks/bench_server.py

# The end-to-end evaluation serves stores built by `nerfhub build` at the default preset
# into benchmarks/stores/ (once, resumed if interrupted) and drives Chromium; the report is
# docs/results/e2e.md, with the time of each phase. The stores build two at a time, fern
# (the longest, the critical path) first: training leaves part of two cores idle, and lego
# and the built-in scene fit beside fern's; the catalogs are the same as one after another.
SHARED := ../shared/data
STORES := benchmarks/stores
E2E_OUT := benchmarks/results/e2e

$(STORES)/lego/catalogs/lego.json:
	$(VENV)/nerfhub build $(SHARED)/nerf_synthetic/lego --store $(STORES)/lego --name lego --preset default

$(STORES)/fern/catalogs/fern.json:
	$(VENV)/nerfhub build $(SHARED)/nerf_llff_data/fern --store $(STORES)/fern --name fern --preset default

$(STORES)/builtin/store/catalogs/builtin.json:
	$(VENV)/nerfhub demo --home $(STORES)/builtin --no-serve

BENCH_STORES := $(STORES)/fern/catalogs/fern.json $(STORES)/lego/catalogs/lego.json \
  $(STORES)/builtin/store/catalogs/builtin.json

# setup.sh --browser first: the varnish it installs brings libjemalloc2, under which the
# builds run (cli/malloc.py)
bench-stores: setup
	@scripts/setup.sh --browser
	$(MAKE) -j2 $(BENCH_STORES)

bench-e2e: bench-stores
	@scripts/setup.sh --browser
	$(VENV)/nerfhub bench e2e --out $(E2E_OUT) --store $(STORES)/lego --scene lego \
	  --store $(STORES)/fern --scene fern --store $(STORES)/builtin/store --scene builtin
	mkdir -p docs/results
	cp $(E2E_OUT)/e2e.md $(E2E_OUT)/*.png docs/results/

# `make bench` is the end-to-end report (from scratch, stores included);
# `make bench-all` runs every benchmark (hours on a few cores)
bench: bench-e2e

bench-all: bench-renderer bench-training bench-texels bench-field bench-profile bench-negotiation bench-server bench-e2e

clean:
	rm -rf .venv client/node_modules .pytest_cache .mypy_cache .ruff_cache
