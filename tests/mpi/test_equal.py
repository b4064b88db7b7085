"""``--backend petsc`` gives the serial run's iterates (run under mpiexec -n 1, 2, 3).

Serial runs solve the metric (and the Gauss-Newton systems) directly, PETSc runs to a
relative residual of 1e-12, so both solve them exactly to the precision that matters
here. Every rank computes the
serial reference itself and asserts the same things on the same (broadcast) numbers.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from preshape_cli.api import optimize_file, run_prepared
from preshape_cli.io.read import read_mesh
from preshape_cli.options import Options, split_keywords
from preshape_cli.problem.build import prepare

UNDER_MPI = "OMPI_COMM_WORLD_SIZE" in os.environ or "PMI_RANK" in os.environ
pytestmark = pytest.mark.skipif(not UNDER_MPI, reason="runs under mpiexec (make test-mpi)")

GRADED = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"
DISK = "1+8*exp(-20*((x+0.3)**2+(y-0.2)**2))"
#: name: (mesh, options). The sample cube with L-BFGS and preshape's defaults but the
#: radius-ratio barrier, and with it for 10 iterations; the paper's graded
#: square (its method: plain gradient descent, step c, fixed boundary, density only);
#: the sphere in the cube and SU2's graded NACA0012 (the graded metric on), density only
#: (with the angle terms, rounding differences
#: of 1e-16 grow to 1e-6 of J over 90 iterations, serial against serial too: docs/large-meshes.md).
CASES = {
    "cube": ("sample_meshes/cube.msh", {"target": "1+0.5*sin(2*pi*x)",
                                        "radius_ratio_barrier": 0.0, "method": "lbfgs"}),
    # the defaults, with the radius-ratio barrier: 10 iterations (over 20, rounding
    # differences grow past 1e-8 of J, serial direct against PETSc CG on 1 rank too)
    "cube_barrier": ("sample_meshes/cube.msh", {"target": "1+0.5*sin(2*pi*x)",
                                                "max_iter": 10, "method": "lbfgs"}),
    # Gauss-Newton, density only, to convergence (ftol, 18 iterations on both): the
    # damped systems solved directly (serial) and by Jacobi-CG to 1e-12 (PETSc)
    "cube_gauss_newton": ("sample_meshes/cube.msh",
                          {"target": "1+0.5*sin(2*pi*x)", "shape_weight": 0.0,
                           "method": "gauss-newton"}),
    "square_gauss_newton": ("sample_meshes/distorted_square.msh",
                            {"target": GRADED, "shape_weight": 0.0,
                             "method": "gauss-newton"}),
    # Gauss-Newton with the defaults (--method auto picks it on both backends: shape
    # terms and quality floors on), 10 iterations. Measured: serial direct against
    # serial CG to 1e-12 differ by at most 1.7e-12 (cube) and 1.5e-11 (disk) of J over
    # these 10 iterations, PETSc on 1 and 2 ranks by as much, so 1e-8 holds with room.
    "cube_gauss_newton_defaults": ("sample_meshes/cube.msh",
                                   {"target": "1+0.5*sin(2*pi*x)", "max_iter": 10}),
    "disk_gauss_newton_defaults": ("sample_meshes/disk_with_hole.msh",
                                   {"target": DISK, "max_iter": 10}),
    "graded_square": ("sample_meshes/distorted_square.msh",
                      {"target": GRADED, "method": "gradient", "step_rule": "paper",
                       "boundary": "fixed", "shape_weight": 0.0}),
    "sphere": ("sample_meshes/sphere_in_cube.msh",
               {"surface": "sphere", "shape_weight": 0.0, "holdall_shape_weight": 0.0}),
    # curved boundaries: sliding on the reconstructed circles, with the domain's measure
    # term (on rank 0), density only, 20 iterations
    "disk": ("sample_meshes/disk_with_hole.msh",
             {"target": DISK, "shape_weight": 0.0, "max_iter": 20}),
    # graded (cell sizes spread 7e3): the graded metric is on, density only, 20 iterations
    "graded_naca": ("tests/data/naca0012_5deg_6814.su2",
                    {"target": "g*(1+3*exp(-((x-1.3)**2+y**2)/0.05))", "shape_weight": 0.0,
                     "max_iter": 20}),
}
TIGHT = 1e-12


def comm():
    from mpi4py import MPI

    return MPI.COMM_WORLD


def serial_options(options: Options) -> Options:
    """``options`` for the serial reference: direct solves (the metric and the
    Gauss-Newton systems), and the ``auto`` angle rule resolved as the PETSc backend
    resolves it (fixed; ``auto`` methods resolve alike on both backends)."""
    pinned = {"min_angle_rule": ("fixed" if options.min_angle_rule == "auto"
                                 else options.min_angle_rule)}
    return Options(**{**vars(options), "solver": "direct", **pinned})


def runs(name: str):
    """(serial result, PETSc result) of case ``name``."""
    path, keywords = CASES[name]
    problem, options = split_keywords(keywords)
    serial = run_prepared(prepare(read_mesh(path), problem), serial_options(options))
    petsc = run_prepared(prepare(read_mesh(path), problem),
                         Options(**{**vars(options), "backend": "petsc",
                                    "linear_rtol": TIGHT}))
    return serial, petsc


@pytest.mark.parametrize("name", sorted(CASES))
def test_same_iterates(name):
    serial, petsc = runs(name)
    assert petsc.stop_reason == serial.stop_reason
    assert petsc.iterations == serial.iterations
    for a, b in zip(serial.history, petsc.history):
        assert b.J == pytest.approx(a.J, rel=1e-8, abs=0), a.iteration
        assert b.inverted_cells == 0
        assert b.line_search_trials == a.line_search_trials
    size = float(np.ptp(serial.problem.points0, axis=0).max())
    assert np.abs(petsc.points - serial.points).max() <= 1e-8 * size
    # every rank holds the same final iterate
    assert np.array_equal(comm().bcast(petsc.points, root=0), petsc.points)


def test_auto_picks_gauss_newton_on_both_backends():
    """``--method auto`` on the sample cube with the defaults: Gauss-Newton on both
    backends (the method the descents resolve, and the direction of their first step
    is a Gauss-Newton one: it left its predicted decrease)."""
    from preshape_cli.parallel.comm import session
    from preshape_cli.parallel.descent import ParallelDescent
    from preshape_cli.solve.descent import Descent

    path, keywords = CASES["cube_gauss_newton_defaults"]
    problem, options = split_keywords({**keywords, "max_iter": 1})
    assert options.method == "auto"
    prepared = prepare(read_mesh(path), problem)
    serial = Descent(prepared.problem, options)
    petsc = ParallelDescent(session(), prepared.problem,
                            Options(**{**vars(options), "backend": "petsc"}))
    assert serial.method == petsc.method == "gauss-newton"
    assert type(petsc.newton).__name__ == "PetscLevenbergMarquardt"
    for descent in (serial, petsc):
        descent.represent(0)
        assert descent.advance()
        assert descent.newton.predicted[0] > 0  # b.U of the Gauss-Newton direction


def test_scaled_mesh_same_iterates_and_diagnosis():
    """The distorted square in other units (x 100), with the angle term and the quality
    floor on: the iterates and the diagnosis's term norms (of d J / d(X / length)) are
    the serial ones."""
    from dataclasses import replace

    mesh = read_mesh("sample_meshes/distorted_square.msh")
    mesh = replace(mesh, points=100.0 * mesh.points)
    problem, options = split_keywords({"target": "1+0.5*sin(2*pi*x/100)", "max_iter": 10})
    serial = run_prepared(prepare(mesh, problem), serial_options(options))
    petsc = run_prepared(prepare(mesh, problem),
                         Options(**{**vars(options), "backend": "petsc",
                                    "linear_rtol": TIGHT}))
    assert petsc.iterations == serial.iterations
    for a, b in zip(serial.history, petsc.history):
        assert b.J == pytest.approx(a.J, rel=1e-8, abs=0), a.iteration
    for key in ("angle_share_gradient", "total_share_gradient"):
        assert petsc.diagnosis[key] == pytest.approx(serial.diagnosis[key], rel=1e-6), key
    assert serial.diagnosis["angle_share_J"] > 0


def test_cli_run_log_and_summary(tmp_path):
    """optimize_file on all ranks: rank 0 writes OUT and one log record per iteration,
    the summary is the serial one plus ``ranks``."""
    folder = comm().bcast(str(tmp_path), root=0)
    path, keywords = CASES["cube"]
    problem, options = split_keywords(keywords)
    serial = optimize_file(path, f"{folder}/s.vtu", problem, serial_options(options),
                           log=f"{folder}/s{comm().rank}.jsonl")
    petsc = optimize_file(path, f"{folder}/p.vtu", problem,
                          Options(**{**vars(options), "backend": "petsc",
                                     "linear_rtol": TIGHT}), log=f"{folder}/p.jsonl")
    comm().barrier()
    with open(f"{folder}/p.jsonl") as handle:
        records = [json.loads(line) for line in handle]
    with open(f"{folder}/s{comm().rank}.jsonl") as handle:
        reference = [json.loads(line) for line in handle]
    assert len(records) == len(reference) == serial.iterations + 1
    for a, b in zip(reference, records):
        assert b["J"] == pytest.approx(a["J"], rel=1e-8, abs=0)
    out = petsc.as_dict()
    assert out.pop("ranks") == comm().size
    assert "ranks" not in serial.as_dict()
    assert set(out) == set(serial.as_dict())
    assert out["iterations"] == serial.iterations
    assert out["stop_reason"] == serial.stop_reason
    assert out["inverted_cells"] == 0
    assert out["exit_code"] == serial.exit_code


def test_freed_memory_goes_back_to_the_system():
    """PETSc's SuperLU_DIST turns glibc's mmap and trimming off at load time;
    :func:`~preshape_cli.parallel.restore_malloc` (called by ``load``) turns them on."""
    from preshape_cli.parallel import restore_malloc

    assert restore_malloc()


def test_the_partition_is_seeded():
    """Two partitions of one mesh in one process are the same, although Scotch's random
    generator has moved on in between (each partition seeds it: PARTITION_SEED)."""
    import ctypes

    from preshape_cli.parallel.comm import session
    from preshape_cli.parallel.partition import partition_cells, seed_scotch

    cells = next(c for t, c in read_mesh("sample_meshes/sphere_in_cube.msh").blocks
                 if t == "tetra")
    first = partition_cells(session(), cells)
    assert seed_scotch() >= 1
    scotch = next(line.split()[-1] for line in open("/proc/self/maps")
                  if "libptscotch-" in line)
    for _ in range(1000):
        ctypes.CDLL(scotch).SCOTCH_randomVal(ctypes.c_int64(1 << 20))
    second = partition_cells(session(), cells)
    assert np.array_equal(first, second)
    assert len(np.unique(first)) == comm().size
