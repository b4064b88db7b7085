# preshape: `make demo` and `make test` create .venv/ and install what they need.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
COMPARE_STAMP := $(VENV)/.installed-compare

.DEFAULT_GOAL := help
.PHONY: help venv demo test samples lint paper bench fuzz compare clean

help: ## Show this help
	@grep -E '^[a-z]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-8s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP) ## Create .venv and install preshape with its dev tools

demo: $(STAMP) ## Optimize the distorted sample square for the paper's non-uniform target into out/
	mkdir -p out
	$(BIN)/preshape optimize sample_meshes/distorted_square.msh out/demo.vtu \
	  --target "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))" --log out/demo.jsonl
	@echo "wrote out/demo.vtu and out/demo.jsonl"

test: $(STAMP) ## Run the test suite
	$(BIN)/python -m pytest

samples: $(STAMP) ## Regenerate sample_meshes/ with gmsh
	$(BIN)/python -m preshape_cli.gmsh_tools --all

lint: $(STAMP) ## ruff
	$(BIN)/ruff check preshape_cli tests compare

paper: $(STAMP) ## Reproduce the paper's examples into docs/paper/REPORT.md
	$(BIN)/python docs/paper/make_report.py

fuzz: $(STAMP) ## Long fuzzing and property runs (5000 property examples, 2000+ fuzz cases)
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest tests/test_properties.py tests/test_fuzz.py tests/test_expression.py -q

bench: $(STAMP) ## Benchmarks (not part of make test); --large adds 1e6 cells
	$(BIN)/python bench/bench.py $(BENCH_ARGS)

$(COMPARE_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev,compare]'
	touch $(COMPARE_STAMP)

compare: $(COMPARE_STAMP) ## Run gmsh, mmg and MFEM TMOP beside preshape into docs/COMPARE.md (not in make test)
	$(BIN)/python -m compare.run $(COMPARE_ARGS)

clean: ## Remove .venv and outputs
	rm -rf $(VENV) out .pytest_cache .hypothesis
