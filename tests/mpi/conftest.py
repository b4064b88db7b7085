"""MPI tests: ``make test-mpi`` runs ``test_equal.py`` under ``mpiexec -n P`` for P = 1,
2, 3 (every rank runs the same tests, in the same order: the runs are collective) and
``test_cli.py`` once without mpiexec (it starts mpiexec itself). Plain ``make test``
ignores this folder (pyproject's ``--ignore=tests/mpi``); without petsc4py every test
here is skipped."""

import os
import subprocess
import sys

import pytest

UNDER_MPI = "OMPI_COMM_WORLD_SIZE" in os.environ or "PMI_RANK" in os.environ


def backend_missing() -> str | None:
    """Why the PETSc backend cannot start here, or None. Checked in a child process, so
    that this one does not initialise MPI (test_cli.py starts mpiexec itself)."""
    if UNDER_MPI:  # started by mpiexec: MPI may start here
        try:
            from preshape_cli.parallel import load

            load()
        except Exception as error:
            return str(error)
        return None
    check = subprocess.run([sys.executable, "-c", "from preshape_cli.parallel import load;"
                            " load()"], capture_output=True, text=True)
    return check.stderr.strip().splitlines()[-1] if check.returncode else None


def pytest_collection_modifyitems(config, items):
    reason = backend_missing()
    if reason is not None:  # no petsc4py / mpi4py: skip, do not fail
        skip = pytest.mark.skip(reason=f"PETSc backend not installed ({reason})")
        for item in items:
            item.add_marker(skip)
