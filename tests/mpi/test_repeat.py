"""Two ``mpiexec -n 2 ... --backend petsc`` runs of one mesh give bitwise the same
result: PT-Scotch partitions with one thread (``SCOTCH_PTHREAD_NUMBER``, set in
``preshape_cli.parallel.load``). With two threads the partition changed from run to run,
and J after 5 iterations on the sphere in the cube with it (6.655147e-4, 6.655159e-4,
6.655146e-4 in three runs). Runs without mpiexec (it starts mpiexec itself)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import meshio
import numpy as np
import pytest

UNDER_MPI = "OMPI_COMM_WORLD_SIZE" in os.environ or "PMI_RANK" in os.environ
pytestmark = pytest.mark.skipif(UNDER_MPI, reason="starts mpiexec itself")

MPIEXEC = ["mpiexec", "-q", "--allow-run-as-root", "--oversubscribe", "-n", "2"]


def run(out) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "SCOTCH_PTHREAD_NUMBER"}
    done = subprocess.run(
        [*MPIEXEC, sys.executable, "-m", "preshape_cli", "optimize",
         "sample_meshes/sphere_in_cube.msh", str(out), "--surface", "sphere",
         "--backend", "petsc", "--max-iter", "5", "--json", "-q"],
        capture_output=True, text=True, timeout=600, env=env)
    assert done.returncode == 6, done.stderr
    return json.loads(done.stdout)


def test_two_runs_are_identical(tmp_path):
    first, second = run(tmp_path / "a.vtu"), run(tmp_path / "b.vtu")
    assert first["J"] == second["J"]
    a, b = (meshio.read(tmp_path / name).points for name in ("a.vtu", "b.vtu"))
    assert np.array_equal(a, b)
