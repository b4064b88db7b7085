# preshape: `make demo` and `make test` create .venv/ and install what they need.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
COMPARE_STAMP := $(VENV)/.installed-compare

.DEFAULT_GOAL := help
.PHONY: help venv demo test samples lint paper bench fuzz compare clean mpi test-mpi

help: ## Show this help
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  make %-9s %s\n", $$1, $$2}'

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
	@if [ -f $(MPI_STAMP) ]; then $(MPI_BIN)/python bench/scaling.py $(SCALING_ARGS); \
	else echo "(make mpi first for the --backend petsc strong-scaling table)"; fi

# make mpi: the PETSc backend (--backend petsc). No petsc4py wheel exists on the package
# index, so Debian's python3-petsc4py (PETSc 3.18, OpenMPI) is installed as root and seen
# by a venv of the system Python (--system-site-packages); it is built against numpy 1.x,
# hence numpy<2 in that venv. PETSC_DIR points petsc4py at the real-scalar PETSc
# (bookworm: /usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real), any version and
# architecture; a deferred variable, looked up again for each recipe line, so that it
# finds PETSc once apt-get has installed it. Not root and no petsc4py: a one-line error.
MPI_VENV := .venv-mpi
MPI_BIN := $(MPI_VENV)/bin
MPI_STAMP := $(MPI_VENV)/.installed
SYSTEM_PYTHON ?= /usr/bin/python3
export PETSC_DIR ?= $(lastword $(sort $(wildcard /usr/lib/petscdir/petsc*/*-linux-gnu-real)))
MPIEXEC ?= mpiexec --allow-run-as-root --oversubscribe
MPI_RANKS ?= 1 2 3

$(MPI_STAMP): pyproject.toml
	@$(SYSTEM_PYTHON) -c "import petsc4py, mpi4py" 2>/dev/null || { \
	  [ "$$(id -u)" = 0 ] || { echo "make mpi: $(SYSTEM_PYTHON) has no petsc4py/mpi4py;" \
	    "run make mpi as root (it apt-get installs python3-petsc4py python3-mpi4py" \
	    "python3-venv)" >&2; exit 1; }; \
	  DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3-petsc4py python3-mpi4py \
	    python3-venv >/dev/null; }
	$(SYSTEM_PYTHON) -m venv --system-site-packages $(MPI_VENV)
	$(MPI_BIN)/python -m pip install --quiet 'numpy<2' -e . pytest
	$(MPI_BIN)/python -c "from petsc4py import PETSc; from mpi4py import MPI"
	touch $(MPI_STAMP)

mpi: $(MPI_STAMP) ## Install the PETSc/MPI backend into .venv-mpi (as root: apt-get python3-petsc4py)

test-mpi: $(MPI_STAMP) ## Run the MPI tests (tests/mpi) on 1, 2 and 3 ranks
	@for p in $(MPI_RANKS); do \
	  echo "== $$p rank(s)"; \
	  $(MPIEXEC) -n $$p $(MPI_BIN)/python -m pytest tests/mpi/test_equal.py -q \
	    -p no:cacheprovider \
	    -o addopts="" || exit 1; \
	done
	$(MPI_BIN)/python -m pytest tests/mpi/test_cli.py tests/mpi/test_repeat.py -q -p no:cacheprovider -o addopts=""

$(COMPARE_STAMP): $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev,compare]'
	touch $(COMPARE_STAMP)

compare: $(COMPARE_STAMP) ## Run gmsh, mmg and MFEM TMOP beside preshape into docs/COMPARE.md (not in make test)
	$(BIN)/python -m compare.run $(COMPARE_ARGS)

clean: ## Remove .venv, .venv-mpi and outputs
	rm -rf $(VENV) $(MPI_VENV) out .pytest_cache .hypothesis
