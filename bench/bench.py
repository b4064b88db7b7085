"""Benchmarks of ``preshape optimize`` (not part of ``make test``).

Run ``make bench`` or ``.venv/bin/python bench/bench.py [--quick] [--large] [--out FILE]``.

Each case runs in a fresh process (multiprocessing "spawn"), so the peak RSS
(``ru_maxrss`` at the end of the case) belongs to that case alone. Per case it reports
the seconds per iteration split into assembly / solve / line search / other (from the
``IterationRecord`` fields; other = per-iteration time minus those three) and "solves
per iteration": seconds per iteration divided by the seconds of ONE solve of the metric
system on the input mesh (assembled with ``MetricAssembler`` on the input points, solved
with ``choose_solver('auto', n, d)`` for the restricted derivative, best of 3).

Cases:

- ``square-uniform`` / ``square-graded``: the paper's 2D examples on
  ``sample_meshes/distorted_square.msh`` with target ``1`` and
  ``2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))``, default options.
- ``sphere``: ``sample_meshes/sphere_in_cube.msh`` with ``surface="sphere"`` and target
  ``1 + 0.5*sin(10*2*pi*x)``, default options (``max_iter=20`` with ``--quick``).
- ``naca-expression`` / ``naca-relative`` / ``naca-field``: the cost of a target that
  locates points in a mesh, on SU2's graded airfoil mesh ``tests/data/naca0012_5deg_6814.su2``
  (6814 triangles), ``max_iter=30``, ``gtol=ftol=0``: the expression
  ``1+3*exp(-((x-1.3)**2+y**2)/0.05)``, the relative target ``g*(...)`` of the same bump
  (g interpolated on the input mesh, located at every evaluation), ``--target-field``
  of the nodal g*(...) (the same located interpolation) and ``naca-background``: that
  field on a background mesh file (the same mesh written to a temporary VTU file,
  ``--target-mesh``). The ratios of their seconds per iteration to the expression's are
  printed (issue 14: at most 1.5).
- ``tri-*`` / ``tet-*``: scaling series on the unit square / unit cube, ~1e4 and 1e5
  cells (and 1e6 with ``--large``). The meshes are built with numpy, not gmsh: a
  structured grid (2 triangles per square, 6 Kuhn tetrahedra per cube) whose interior
  nodes are jittered by a uniform random offset of up to 10% of h per coordinate (seed
  0). Target ``1+0.5*sin(2*pi*x)*cos(2*pi*y)``, ``gtol=ftol=0`` and a fixed
  ``max_iter`` (``--series-iter``, default 10; 5 with ``--quick``) so every series case
  runs the same number of iterations and seconds/iteration is comparable.

- ``tet-1e5-defaults`` (and ``tet-1e6-defaults`` with ``--large``): the same cubes with
  default options, to their tolerance (issue 31): the method ``auto`` picks, the stop
  reason, the line-search trials of the first iteration, set-up seconds, seconds per
  iteration and peak RSS.

The methods section (``bench/methods.py``; ``--only methods`` runs it alone, ``--quick``
leaves out its 1e5-triangle disk) runs L-BFGS and Gauss-Newton on the paper's squares,
the sphere, issue 14's strong-target disk (defaults and ``--shape-weight 0``) and that
disk at 1e5 triangles: iterations and seconds to come within 5% of the best J known,
and the density ratio p1..p99 / smallest angle they end at. The density/angle front
(``bench/front.py``; ``--only front``, ``--quick`` leaves out its cube) runs issue 14's
strong-target cases over method x angle threshold x radius-ratio floor. Gauss-Newton's assembly
and solve fall in the "other" column of the case table. The large surface
(``bench/surface.py``; ``--only surface``, and in the full bench with ``--large``) runs
a graded 1e5-node torus (1e6 with ``--large``) with defaults: set-up, seconds per
iteration, first-iteration trials, iterations, peak RSS and the nodes' distance from the
reconstruction and from the exact torus.

Per case it also records the CPU time of ``api.optimize`` (a hint of a busy machine).
Afterwards it fits the growth exponent of seconds/iteration against cells (log-log
least squares) for each series, times ``preshape --help`` (best of 5) and a whole
``preshape optimize`` process (best of ``PROCESS_REPEATS``) on the graded square and on
the sphere, prints ``os.cpu_count()`` and writes everything to ``--out`` (JSON) plus
the printed table to the same name with ``.txt``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import multiprocessing
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# Measure what the CLI process does: preshape_cli.cli sets these before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "sample_meshes"
GRADED = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"
SPHERE_TARGET = "1 + 0.5*sin(10*2*pi*x)"
SERIES_TARGET = "1+0.5*sin(2*pi*x)*cos(2*pi*y)"
NACA = ROOT / "tests" / "data" / "naca0012_5deg_6814.su2"
NACA_BUMP = "(1+3*exp(-((x-1.3)**2+y**2)/0.05))"
NACA_ITER = 30
#: Whole ``preshape optimize`` processes are timed best of this many: one run on this
#: 2-core machine varies by +-5% (the graded square: 0.85-0.93 s).
PROCESS_REPEATS = 5
JITTER = 0.1  # fraction of h
SERIES_2D = {"1e4": 71, "1e5": 224, "1e6": 707}  # 2 n^2 triangles
SERIES_3D = {"1e4": 12, "1e5": 26, "1e6": 55}  # 6 n^3 tetrahedra


# ---------------------------------------------------------------- structured meshes

def square_mesh(n: int, seed: int = 0):
    """Unit square, n x n squares of 2 triangles each, interior nodes jittered."""
    import numpy as np

    h = 1.0 / n
    x, y = np.meshgrid(np.linspace(0.0, 1.0, n + 1), np.linspace(0.0, 1.0, n + 1),
                       indexing="ij")
    points = np.column_stack([x.ravel(), y.ravel()])
    index = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a = index[:-1, :-1].ravel()
    b = index[1:, :-1].ravel()
    c = index[1:, 1:].ravel()
    d = index[:-1, 1:].ravel()
    cells = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    interior = ((points > 0.0) & (points < 1.0)).all(axis=1)
    rng = np.random.default_rng(seed)
    points[interior] += rng.uniform(-JITTER * h, JITTER * h, (int(interior.sum()), 2))
    return points, cells


def cube_mesh(n: int, seed: int = 0):
    """Unit cube, n^3 cubes of 6 Kuhn tetrahedra each, interior nodes jittered."""
    import itertools

    import numpy as np

    h = 1.0 / n
    grid = np.linspace(0.0, 1.0, n + 1)
    x, y, z = np.meshgrid(grid, grid, grid, indexing="ij")
    points = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    index = np.arange((n + 1) ** 3).reshape(n + 1, n + 1, n + 1)

    def corner(offset):
        i, j, k = offset
        return index[i:n + i, j:n + j, k:n + k].ravel()

    tets = []
    for perm in itertools.permutations(range(3)):
        offset = [0, 0, 0]
        path = [corner(offset)]
        for axis in perm:
            offset[axis] = 1
            path.append(corner(offset))
        tets.append(np.column_stack(path))
    cells = np.concatenate(tets)
    e1, e2, e3 = (points[cells[:, i]] - points[cells[:, 0]] for i in (1, 2, 3))
    negative = np.einsum("ij,ij->i", np.cross(e1, e2), e3) < 0
    cells[negative, 1], cells[negative, 2] = cells[negative, 2], cells[negative, 1].copy()
    interior = ((points > 0.0) & (points < 1.0)).all(axis=1)
    rng = np.random.default_rng(seed)
    points[interior] += rng.uniform(-JITTER * h, JITTER * h, (int(interior.sum()), 3))
    return points, cells


# ---------------------------------------------------------------- one case (child process)

def time_one_solve(problem) -> float:
    """Best of 3 seconds of one solve of a new metric system on the input points:
    factorisation (or preconditioner set-up) plus one solve, with the 'auto' solver."""
    import numpy as np

    from preshape_cli.metric.assembly import MetricAssembler
    from preshape_cli.metric.solvers import choose_solver, rigid_motions
    from preshape_cli.options import Options

    opts = Options()
    points = problem.points0
    n, d = points.shape
    _, gradient = problem.density.value_and_gradient(points)
    gradient = problem.split(gradient, points)
    assembler = MetricAssembler(problem.metric_cells, n, d, problem.fixed)
    matrix, _ = assembler.assemble(points, problem.mu, opts.alpha_le, opts.alpha_l2)
    rhs = assembler.restrict(gradient)
    factor = choose_solver("auto", matrix.shape[0], d)
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        solution = factor(matrix, rigid_motions(points, assembler.free_dofs))(rhs, None)
        best = min(best, time.perf_counter() - t0)
    assert np.isfinite(solution).all()
    return best


def run_case(spec: dict) -> dict:
    """Run one case (in a fresh process) and return its measurements."""
    import numpy as np

    from preshape_cli import api
    from preshape_cli.io.mesh_file import MeshFile
    from preshape_cli.io.read import read_mesh

    if spec["mesh"] == "square":
        points, cells = square_mesh(spec["n"])
        mesh = MeshFile(None, points, [("triangle", cells)])
    elif spec["mesh"] == "cube":
        points, cells = cube_mesh(spec["n"])
        mesh = MeshFile(None, points, [("tetra", cells)])
    elif spec["mesh"] == "naca":
        mesh = naca_mesh(with_field=spec.get("target_field") is not None)
    else:
        mesh = str(SAMPLES / spec["mesh"])

    cpu_marks: list[float] = []  # process CPU time at each iteration record

    def mark(record) -> None:
        cpu_marks.append(time.process_time())

    cpu0 = time.process_time()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        target_mesh = None
        if spec.get("target_mesh"):
            from preshape_cli.io.write import write_mesh

            background = naca_mesh(with_field=True)
            target_mesh = Path(tmp) / "background.vtu"
            write_mesh(target_mesh, background, background.points,
                       {"q": background.point_data["q"]}, {})
            mesh = read_mesh(NACA)
        result = api.optimize(mesh, target=spec["target"], surface=spec.get("surface"),
                              target_field=spec.get("target_field"), target_mesh=target_mesh,
                              callback=mark, **spec.get("options", {}))
    total = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    problem = result.prepared.problem
    one_solve = time_one_solve(problem)

    history = result.history
    k = result.iterations
    steps = history[1:]
    per_iteration = (history[-1].seconds - history[0].seconds) / k if k else float("nan")
    assembly = float(np.mean([r.assembly_seconds for r in steps])) if k else float("nan")
    solve = float(np.mean([r.solve_seconds for r in steps])) if k else float("nan")
    line_search = float(np.mean([r.line_search_seconds for r in steps])) if k else float("nan")
    return {
        "case": spec["case"],
        "nodes": int(len(problem.points0)),
        "cells": int(len(problem.tracked_cells)),
        "metric_cells": int(len(problem.metric_cells)),
        "iterations": int(k),
        "stop_reason": result.stop_reason,
        "method": result.options.method_for(problem.tracked_cells.shape[1],
                                            len(problem.points0), problem.points0.shape[1],
                                            problem.metric_cells.shape[1]),
        "first_trials": int(history[1].line_search_trials) if k else 0,
        "J0": float(result.J0),
        "J": float(result.J),
        "total_seconds": total,
        "setup_seconds": float(history[0].seconds),
        "seconds_per_iteration": per_iteration,
        "assembly_per_iteration": assembly,
        "solve_per_iteration": solve,
        "line_search_per_iteration": line_search,
        "other_per_iteration": per_iteration - assembly - solve - line_search,
        "one_solve_seconds": one_solve,
        "solves_per_iteration": per_iteration / one_solve,
        "cpu_seconds": cpu,
        "cpu_per_iteration": (cpu_marks[-1] - cpu_marks[0]) / k if k else float("nan"),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def naca_mesh(with_field: bool):
    """The NACA0012 mesh, with the point field ``q`` = g * bump when ``with_field``."""
    from preshape_cli.domain.selection import select_cells
    from preshape_cli.io.read import read_mesh
    from preshape_cli.targets.density import initial_density
    from preshape_cli.targets.expression import Expression

    mesh = read_mesh(NACA)
    if with_field:
        selection = select_cells(mesh)
        g = initial_density(selection.points, selection.cells)
        mesh.point_data["q"] = g * Expression.parse(NACA_BUMP).value(selection.points)
    return mesh


def run_in_fresh_process(spec: dict) -> dict:
    context = multiprocessing.get_context("spawn")
    with context.Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(run_case, (spec,))


# ---------------------------------------------------------------- CLI timings

def wall(command: list[str], repeats: int) -> tuple[float, int]:
    """Best wall seconds of ``repeats`` runs of ``command`` and the last exit code."""
    best, code = float("inf"), 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        code = subprocess.run(command, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL).returncode
        best = min(best, time.perf_counter() - t0)
    return best, code


# ---------------------------------------------------------------- main

def cases(args) -> list[dict]:
    sphere_options = {"max_iter": 20} if args.quick else {}
    series_options = {"max_iter": args.series_iter, "gtol": 0.0, "ftol": 0.0}
    sizes = ["1e4", "1e5", "1e6"] if args.large else ["1e4", "1e5"]
    specs = [
        {"case": "square-uniform", "mesh": "distorted_square.msh", "target": "1"},
        {"case": "square-graded", "mesh": "distorted_square.msh", "target": GRADED},
        {"case": "sphere", "mesh": "sphere_in_cube.msh", "target": SPHERE_TARGET,
         "surface": "sphere", "options": sphere_options},
    ]
    naca_options = {"max_iter": NACA_ITER, "gtol": 0.0, "ftol": 0.0}
    specs += [
        {"case": "naca-expression", "mesh": "naca", "target": "1+3*exp(-((x-1.3)**2+y**2)/0.05)",
         "options": naca_options},
        {"case": "naca-relative", "mesh": "naca", "target": f"g*{NACA_BUMP}",
         "options": naca_options},
        {"case": "naca-field", "mesh": "naca", "target": None, "target_field": "q",
         "options": naca_options},
        {"case": "naca-background", "mesh": "naca", "target": None, "target_mesh": True,
         "options": naca_options},
    ]
    for size in sizes:
        specs.append({"case": f"tri-{size}", "series": "2D", "mesh": "square",
                      "n": SERIES_2D[size], "target": SERIES_TARGET,
                      "options": series_options})
    for size in sizes:
        specs.append({"case": f"tet-{size}", "series": "3D", "mesh": "cube",
                      "n": SERIES_3D[size], "target": SERIES_TARGET,
                      "options": series_options})
    for size in sizes[1:]:  # issue 31: the tetrahedra with defaults, to their tolerance
        specs.append({"case": f"tet-{size}-defaults", "mesh": "cube", "n": SERIES_3D[size],
                      "target": SERIES_TARGET})
    return specs


HEADER = ("case", "nodes", "cells", "metric", "method", "iter", "stop", "1st trials",
          "total s", "setup s", "cpu s", "s/iter", "assembly", "solve", "line srch", "other",
          "1 solve s", "solves/it", "peak MB")


def row(r: dict) -> tuple:
    return (r["case"], r["nodes"], r["cells"], r["metric_cells"], r["method"],
            r["iterations"], r["stop_reason"], r["first_trials"],
            f"{r['total_seconds']:.2f}", f"{r['setup_seconds']:.2f}", f"{r['cpu_seconds']:.1f}",
            f"{r['seconds_per_iteration']:.4f}", f"{r['assembly_per_iteration']:.4f}",
            f"{r['solve_per_iteration']:.4f}", f"{r['line_search_per_iteration']:.4f}",
            f"{r['other_per_iteration']:.4f}", f"{r['one_solve_seconds']:.4f}",
            f"{r['solves_per_iteration']:.1f}", f"{r['peak_rss_mb']:.0f}")


def format_table(rows: list[tuple], header: tuple = HEADER) -> str:
    widths = [max(len(str(x[i])) for x in [header, *rows]) for i in range(len(header))]
    lines = []
    for values in [header, *rows]:
        cells = [str(v).ljust(w) if i == 0 else str(v).rjust(w)
                 for i, (v, w) in enumerate(zip(values, widths))]
        lines.append("  ".join(cells))
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def growth_exponent(results: list[dict]) -> float | None:
    """Least-squares slope of log(seconds/iteration) against log(cells)."""
    import numpy as np

    usable = [r for r in results if r["iterations"] > 0]
    if len(usable) < 2:
        return None
    cells = np.log([r["cells"] for r in usable])
    seconds = np.log([r["seconds_per_iteration"] for r in usable])
    return float(np.polyfit(cells, seconds, 1)[0])


#: Weights beta of the angle term swept with sliding boundary nodes (threshold default
#: 30 degrees), and thresholds swept at the default beta.
FRONT_BETAS = (0.0, 10.0, 30.0, 100.0, 300.0, 1000.0)
FRONT_MIN_ANGLES = (25.0, 32.0, 35.0)
#: Issue 8's bounds: density ratio p1..p99 per target, smallest angle, angle p1.
FRONT_BOUNDS = {"uniform": (0.93, 1.07), "graded": (0.90, 1.15)}
FRONT_ANGLE_BOUNDS = (20.0, 28.0)


def shape_front() -> list[dict]:
    """Density against shape on the paper's two 2D examples (distorted_square.msh,
    defaults otherwise): the paper's method (fixed boundary, beta = 0) and the fixed
    boundary with the default angle term, then sliding
    boundary nodes with the angle weight beta swept (``FRONT_BETAS``) at the default
    threshold, and the threshold swept (``FRONT_MIN_ANGLES``) at the default beta.

    Per run: density ratio p1/p99 over the cells, the smallest angle of all cells, the
    1st percentile of each cell's smallest angle, iterations, stop reason, wall seconds
    of ``api.optimize``, and ``ok``: issue 8's bounds all hold.
    """
    import numpy as np

    from preshape_cli.api import optimize
    from preshape_cli.geometry.simplices import triangle_angles
    from preshape_cli.options import DEFAULT_MIN_ANGLE, Options

    beta0, angle0 = Options().shape_weight, DEFAULT_MIN_ANGLE[2]
    settings = [("fixed", 0.0, angle0), ("fixed", beta0, angle0)]
    settings += [("slide", beta, angle0) for beta in FRONT_BETAS]
    settings += [("slide", beta0, angle) for angle in FRONT_MIN_ANGLES]
    rows = []
    for name, target in (("uniform", "1"), ("graded", GRADED)):
        for boundary, beta, angle in settings:
            start = time.perf_counter()
            r = optimize(SAMPLES / "distorted_square.msh", target=target,
                         boundary=boundary, shape_weight=beta, min_angle=angle)
            seconds = time.perf_counter() - start
            ratio = r.cell_fields()["density_ratio"]
            angles = triangle_angles(r.points, r.problem.tracked_cells).min(axis=1)
            row = {
                "target": name, "boundary": boundary, "beta": beta, "min_angle_threshold": angle,
                "iterations": r.iterations, "stop_reason": r.stop_reason,
                "seconds": seconds,
                "ratio_p01": float(np.percentile(ratio, 1)),
                "ratio_p99": float(np.percentile(ratio, 99)),
                "min_angle": float(angles.min()),
                "angle_p01": float(np.percentile(angles, 1)),
            }
            low, high = FRONT_BOUNDS[name]
            row["ok"] = bool(low <= row["ratio_p01"] and row["ratio_p99"] <= high
                             and row["min_angle"] >= FRONT_ANGLE_BOUNDS[0]
                             and row["angle_p01"] >= FRONT_ANGLE_BOUNDS[1])
            rows.append(row)
    return rows


#: Issue 14's strong target: a disk of radius 1 with a hole of radius 0.3 centred at
#: (0.35, 0.05), gmsh h = 0.04, and a Gaussian refinement x9 off the hole.
DISK_TARGET = "1+8*exp(-20*((x+0.3)**2+(y-0.2)**2))"
DISK_H = 0.04
#: Issue 14's bounds on it with defaults: exit 0, density ratio p1..p99 within
#: [0.90, 1.12], smallest angle >= 18 degrees.
DISK_BOUNDS = (0.90, 1.12, 18.0)
#: Settings of the strong-target front: (label, keywords of api.optimize).
DISK_SETTINGS = (
    ("defaults", {}),
    ("--min-angle 25", {"min_angle": 25.0}),
    ("--min-angle 20", {"min_angle": 20.0}),
    ("--shape-weight 0", {"shape_weight": 0.0}),
    ("--radius-ratio-floor 0", {"radius_ratio_floor": 0.0}),
    ("--min-angle 20 --radius-ratio-floor 0", {"min_angle": 20.0, "radius_ratio_floor": 0.0}),
    ("--angle-floor 0 --radius-ratio-floor 0", {"angle_floor": 0.0, "radius_ratio_floor": 0.0}),
    ("defaults, --max-iter 400", {"max_iter": 400}),
)


def disk_with_hole(path: Path, h: float = DISK_H) -> Path:
    """Write the strong-target disk (``DISK_TARGET``'s mesh): the ``disk_with_hole``
    sample of :mod:`preshape_cli.samples.gmsh_tools` at size ``h`` (at the default h = 0.04 it
    is ``sample_meshes/disk_with_hole.msh``)."""
    from preshape_cli.samples.gmsh_tools import generate_sample

    generate_sample("disk_with_hole", path, h)
    return path


def strong_front() -> list[dict]:
    """Density against shape on issue 14's strong target (``disk_with_hole``,
    ``DISK_TARGET``): defaults, lower angle thresholds, no angle term, no quality floor
    (``DISK_SETTINGS``). Per run: J0/J, density ratio p1/p99, smallest angle and its
    1st percentile, iterations, stop reason, exit code, seconds, what held the density
    back (the summary's ``held_back_by``) and ``ok``: ``DISK_BOUNDS`` and exit 0."""
    import numpy as np

    from preshape_cli.api import optimize
    from preshape_cli.geometry.simplices import triangle_angles
    from preshape_cli.run.summary import summarize

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        mesh = disk_with_hole(Path(tmp) / "disk.msh")
        for label, keywords in DISK_SETTINGS:
            start = time.perf_counter()
            r = optimize(mesh, target=DISK_TARGET, **keywords)
            seconds = time.perf_counter() - start
            summary = summarize(r, mesh, Path(tmp) / "out.vtu", seconds)
            angles = triangle_angles(r.points, r.problem.tracked_cells).min(axis=1)
            row = {"setting": label, "iterations": r.iterations,
                   "stop_reason": str(r.stop_reason), "exit_code": r.stop_reason.exit_code,
                   "seconds": seconds, "J_drop": r.J0 / r.J,
                   "ratio_p01": summary.density_ratio_p01,
                   "ratio_p99": summary.density_ratio_p99,
                   "min_angle": float(angles.min()),
                   "angle_p01": float(np.percentile(angles, 1)),
                   "held_back_by": summary.held_back_by}
            low, high, angle = DISK_BOUNDS
            row["ok"] = bool(row["exit_code"] == 0 and low <= row["ratio_p01"]
                             and row["ratio_p99"] <= high and row["min_angle"] >= angle)
            rows.append(row)
    return rows


def methods_section(say, only_small: bool) -> list[dict]:
    """Print and return the methods benchmark (``bench/methods.py``)."""
    from methods import HEADER as METHODS_HEADER
    from methods import REACH, method_front, table_rows

    rows = method_front(only_small=only_small)
    say()
    say(f"methods (issue 14): iterations and seconds (IterationRecord.seconds) until J <="
        f" {REACH:g} x the best J known (the smallest J of the case's runs, with a"
        " 400-iteration Gauss-Newton run where listed); the density ratio p1..p99 and"
        " smallest angle they end at; defaults otherwise (--quick leaves out disk-1e5)")
    say(format_table(table_rows(rows), header=METHODS_HEADER))
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--large", action="store_true", help="add the ~1e6-cell cases")
    parser.add_argument("--quick", action="store_true",
                        help="cap the sphere at max_iter=20 and the series at 5 iterations")
    parser.add_argument("--series-iter", type=int, default=None,
                        help="max_iter of the scaling series (default 10, 5 with --quick)")
    parser.add_argument("--only", metavar="PREFIX", action="append", default=None,
                        help="run only the cases whose name starts with PREFIX (repeatable,"
                             " e.g. --only tri --only sphere; --only methods: the methods"
                             " benchmark, bench/methods.py; --only front: the density/angle"
                             " front, bench/front.py; --only graded: the graded metric,"
                             " bench/graded.py; --only surface: a 1e5-node closed surface,"
                             " bench/surface.py, 1e6 too with --large, which alone runs"
                             " it in the full bench); skips the CLI timings and"
                             " the shape front")
    parser.add_argument("--out", type=Path, default=None,
                        help="JSON file (default bench_results/bench-<date>.json); the table"
                             " also goes to the same name with .txt")
    args = parser.parse_args(argv)
    if args.series_iter is None:
        args.series_iter = 5 if args.quick else 10
    out = args.out or ROOT / "bench_results" / f"bench-{datetime.date.today().isoformat()}.json"
    out.parent.mkdir(parents=True, exist_ok=True)

    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    say(f"preshape benchmarks {datetime.datetime.now().isoformat(timespec='seconds')}"
        f"  python {platform.python_version()}  {platform.machine()}"
        f"  cpu_count={os.cpu_count()}")
    say(f"series: structured numpy meshes, interior jitter {JITTER:.0%} of h,"
        f" target {SERIES_TARGET}, max_iter={args.series_iter}, gtol=ftol=0")

    specs = [spec for spec in cases(args)
             if args.only is None or any(spec["case"].startswith(p) for p in args.only)]
    results = []
    for spec in specs:
        print(f"  running {spec['case']} ...", file=sys.stderr, flush=True)
        result = run_in_fresh_process(spec)
        result["series"] = spec.get("series")
        results.append(result)
        print(f"    {result['case']}: {result['total_seconds']:.1f} s,"
              f" {result['iterations']} iterations ({result['stop_reason']})",
              file=sys.stderr, flush=True)

    say()
    say(format_table([row(r) for r in results]))
    say("seconds per iteration = (record[k].seconds - record[0].seconds) / k; the split is"
        " the mean of records 1..k; total s = wall of api.optimize (read + setup + run);"
        " metric = cells the metric is assembled on (the hold-all for the sphere);"
        " cpu s = process CPU time of api.optimize (all threads; cpu s well below total s"
        " means the machine was busy); peak MB = ru_maxrss of the case's process")
    say("stop reasons: " + ", ".join(f"{r['case']}={r['stop_reason']}" for r in results))

    by_case = {r["case"]: r for r in results}
    target_cost = {}
    if "naca-expression" in by_case:
        for measure, label in (("seconds_per_iteration", "wall"), ("cpu_per_iteration", "cpu")):
            base = by_case["naca-expression"][measure]
            parts = [f"expression {base:.4f}"]
            for kind in ("relative", "field", "background"):
                if f"naca-{kind}" in by_case:
                    seconds = by_case[f"naca-{kind}"][measure]
                    target_cost[f"{kind}_{label}"] = seconds / base
                    parts.append(f"{kind} {seconds:.4f} (x{seconds / base:.2f})")
            say(f"target cost on {NACA.name}, {label} s/iter over {NACA_ITER} iterations: "
                + ", ".join(parts) + "; issue 14 asks for at most x1.5")

    exponents = {}
    for series in ("2D", "3D"):
        exponent = growth_exponent([r for r in results if r["series"] == series])
        exponents[series] = exponent
        text = "n/a" if exponent is None else f"{exponent:.2f}"
        say(f"growth exponent of s/iter vs cells, {series} series: {text}")

    methods, density_front = [], []
    if args.only is None or any("methods".startswith(p) for p in args.only):
        methods = methods_section(say, only_small=args.quick)
    if args.only is None or any("front".startswith(p) for p in args.only):
        from front import front_section  # bench/front.py

        density_front = front_section(say, format_table, quick=args.quick)
    graded = []
    if args.only is None or any("graded".startswith(p) for p in args.only):
        from graded import graded_section  # bench/graded.py

        graded = graded_section(say, format_table)
    surface = []
    if (args.large if args.only is None
            else any("surface".startswith(p) for p in args.only)):
        from surface import surface_section  # bench/surface.py

        surface = surface_section(say, format_table, large=args.large)
    if args.only is not None:
        report = {"methods": methods, "density_angle_front": density_front,
                  "graded_metric": graded, "large_surface": surface,
                  "date": datetime.datetime.now().isoformat(timespec="seconds"),
                  "cpu_count": os.cpu_count(), "cases": results, "growth_exponent": exponents,
                  "target_cost": target_cost}
        out.write_text(json.dumps(report, indent=2) + "\n")
        out.with_suffix(".txt").write_text("\n".join(lines) + "\n")
        return 0

    preshape = str(Path(sys.executable).parent / "preshape")
    help_seconds, help_code = wall([preshape, "--help"], 5)
    with tempfile.TemporaryDirectory() as tmp:
        command = [preshape, "optimize", str(SAMPLES / "distorted_square.msh"),
                   str(Path(tmp) / "out.vtu"), "--target", GRADED, "-q"]
        optimize_seconds, optimize_code = wall(command, PROCESS_REPEATS)
        sphere_command = [preshape, "optimize", str(SAMPLES / "sphere_in_cube.msh"),
                          str(Path(tmp) / "sphere.vtu"), "--surface", "sphere",
                          "--target", SPHERE_TARGET, "-q"]
        sphere_seconds, sphere_code = wall(sphere_command, PROCESS_REPEATS)
    say(f"preshape --help wall (best of 5): {help_seconds:.3f} s (exit {help_code})")
    say(f"preshape optimize distorted_square.msh graded target, process wall (best of"
        f" {PROCESS_REPEATS}): {optimize_seconds:.2f} s (exit {optimize_code})")
    say(f"preshape optimize sphere_in_cube.msh --surface sphere, process wall (best of"
        f" {PROCESS_REPEATS}): {sphere_seconds:.2f} s (exit {sphere_code})")
    say(f"cpu_count: {os.cpu_count()}")

    front = shape_front()
    say()
    say("shape front on distorted_square.msh (defaults otherwise); bounds: density ratio"
        " p1..p99 within [0.93, 1.07] uniform, [0.90, 1.15] graded; angle p1 = 1st"
        " percentile of each cell's smallest angle")
    say(format_table([(f["target"], f["boundary"], f"{f['beta']:g}",
                       f"{f['min_angle_threshold']:g}", f["iterations"],
                       f"{f['ratio_p01']:.3f}", f"{f['ratio_p99']:.3f}",
                       f"{f['min_angle']:.1f}", f"{f['angle_p01']:.1f}",
                       "yes" if f["ok"] else "no") for f in front],
                     header=("target", "boundary", "beta", "theta0", "iter", "ratio p1",
                             "ratio p99", "min angle", "angle p1", "meets issue 8")))

    strong = strong_front()
    say()
    say(f"strong-target front: disk r=1 with a hole r=0.3 at (0.35, 0.05), gmsh h={DISK_H},"
        f" target {DISK_TARGET}; bounds (issue 14): exit 0, density ratio p1..p99 within"
        f" [{DISK_BOUNDS[0]:.2f}, {DISK_BOUNDS[1]:.2f}], smallest angle >= {DISK_BOUNDS[2]:g}")
    say(format_table([(f["setting"], f["iterations"], f"{f['stop_reason']} ({f['exit_code']})",
                       f"{f['J_drop']:.1f}", f"{f['ratio_p01']:.3f}", f"{f['ratio_p99']:.3f}",
                       f"{f['min_angle']:.1f}", f"{f['angle_p01']:.1f}",
                       ",".join(f["held_back_by"]) or "-", f"{f['seconds']:.1f}",
                       "yes" if f["ok"] else "no") for f in strong],
                     header=("setting", "iter", "stop (exit)", "J0/J", "ratio p1", "ratio p99",
                             "min angle", "angle p1", "held back by", "s", "meets issue 14")))

    report = {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpu_count": os.cpu_count(),
        "args": {"large": args.large, "quick": args.quick, "series_iter": args.series_iter},
        "series_mesh": f"structured numpy grid, interior jitter {JITTER} h, seed 0",
        "cases": results,
        "shape_front": front,
        "strong_front": strong,
        "methods": methods,
        "density_angle_front": density_front, "graded_metric": graded,
        "large_surface": surface,
        "growth_exponent": exponents,
        "target_cost": target_cost,
        "cli": {"help_seconds": help_seconds, "help_exit": help_code,
                "optimize_seconds": optimize_seconds, "optimize_exit": optimize_code,
                "sphere_seconds": sphere_seconds, "sphere_exit": sphere_code},
    }
    out.write_text(json.dumps(report, indent=2) + "\n")
    out.with_suffix(".txt").write_text("\n".join(lines) + "\n")
    print(f"wrote {out} and {out.with_suffix('.txt')}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
