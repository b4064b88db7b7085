"""The methods benchmark of ``bench/bench.py`` (issue 14): L-BFGS against Gauss-Newton.

Per case and method (``METHODS``) one ``api.optimize`` run with the method's defaults,
recording J and the wall seconds at every iteration (``IterationRecord.seconds``), plus,
on the cases marked ``long``, one long Gauss-Newton run (``LONG_ITER`` iterations,
gtol = ftol = 0) for the best J known. The best J known of a case is the smallest J
any of its runs reached. Per run it reports the iterations and seconds until
``J <= REACH * J_best`` (``-`` if never), the final J0/J, the density ratio p1..p99,
the smallest angle (triangle corners, tetrahedra dihedral; the sphere: its surface
triangles), the iterations, stop reason and wall seconds.

Cases: the paper's squares (uniform and graded target), the sphere in the cube, the
sample cube and the sphere surface (issue 31), issue 14's disk with a hole and strong
target with defaults and with ``--shape-weight 0``, and the same disk at h = 0.0085
(about 1e5 triangles).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SAMPLES = ROOT / "sample_meshes"
GRADED = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"
SPHERE_TARGET = "1 + 0.5*sin(10*2*pi*x)"
DISK_TARGET = "1+8*exp(-20*((x+0.3)**2+(y-0.2)**2))"
CUBE_TARGET = "1+0.5*sin(2*pi*x)"
SPHERE_SURFACE_TARGET = "1+0.5*sin(3*2*pi*x)"
#: h of the ~1e5-triangle disk (4318 triangles at h = 0.04).
LARGE_DISK_H = 0.0085
METHODS = ("lbfgs", "gauss-newton")
#: "Reached" means J <= REACH * best J known (issue 14: within 5%).
REACH = 1.05
LONG_ITER = 400

#: (case, mesh, keywords of api.optimize, whether to add the long run)
CASES = (
    ("square-uniform", "distorted_square.msh", {"target": "1"}, True),
    ("square-graded", "distorted_square.msh", {"target": GRADED}, True),
    ("sphere", "sphere_in_cube.msh", {"target": SPHERE_TARGET, "surface": "sphere"}, False),
    ("cube", "cube.msh", {"target": CUBE_TARGET}, False),
    ("sphere-surface", "sphere_surface.stl", {"target": SPHERE_SURFACE_TARGET}, False),
    ("disk", "disk_with_hole.msh", {"target": DISK_TARGET}, True),
    ("disk --shape-weight 0", "disk_with_hole.msh",
     {"target": DISK_TARGET, "shape_weight": 0.0}, True),
    ("disk-1e5", "large-disk", {"target": DISK_TARGET}, False),
)


def one_run(mesh, keywords: dict) -> dict:
    """One ``api.optimize`` run: its J and seconds per iteration and its front."""
    import numpy as np

    from preshape_cli.api import optimize
    from preshape_cli.geometry.simplices import cell_angles

    trace: list[tuple[float, float]] = []
    start = time.perf_counter()
    r = optimize(mesh, callback=lambda rec: trace.append((rec.J, rec.seconds)), **keywords)
    seconds = time.perf_counter() - start
    ratio = r.cell_fields()["density_ratio"]
    angles = cell_angles(r.points, r.problem.tracked_cells)
    return {"method": keywords.get("method"), "iterations": r.iterations,
            "stop_reason": str(r.stop_reason), "seconds": seconds, "J0": r.J0, "J": r.J,
            "trace": trace, "ratio_p01": float(np.percentile(ratio, 1)),
            "ratio_p99": float(np.percentile(ratio, 99)),
            "min_angle": float(np.min(angles))}


def reached(run: dict, best: float) -> tuple[int | None, float | None]:
    """The first iteration (and its seconds) with J <= REACH * best, or (None, None)."""
    for iteration, (value, seconds) in enumerate(run["trace"]):
        if value <= REACH * best:
            return iteration, seconds
    return None, None


def method_front(only_small: bool = False) -> list[dict]:
    """Every case of ``CASES`` with every method (module docstring); ``only_small``
    leaves out the 1e5-triangle disk."""
    from preshape_cli.samples.gmsh_tools import generate_sample

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case, mesh_name, keywords, long in CASES:
            if mesh_name == "large-disk":
                if only_small:
                    continue
                mesh = Path(tmp) / "disk-1e5.msh"
                generate_sample("disk_with_hole", mesh, LARGE_DISK_H)
            else:
                mesh = SAMPLES / mesh_name
            runs = [one_run(mesh, {**keywords, "method": m}) for m in METHODS]
            if long:
                extra = one_run(mesh, {**keywords, "method": "gauss-newton",
                                       "max_iter": LONG_ITER, "gtol": 0.0, "ftol": 0.0})
                extra["method"] = f"gauss-newton, {LONG_ITER} it"
                runs.append(extra)
            best = min(min(v for v, _ in run["trace"]) for run in runs)
            for run in runs:
                iterations, seconds = reached(run, best)
                run.update(case=case, best_J=best, reach_iterations=iterations,
                           reach_seconds=seconds)
                del run["trace"]
                rows.append(run)
    return rows


HEADER = ("case", "method", "iter", "stop", "J0/J", "J/best", "it to 1.05 best",
          "s to 1.05 best", "ratio p1", "ratio p99", "min angle", "s")


def table_rows(rows: list[dict]) -> list[tuple]:
    """The printed rows of :func:`method_front`'s result."""
    return [(r["case"], r["method"], r["iterations"], r["stop_reason"],
             f"{r['J0'] / r['J']:.1f}", f"{r['J'] / r['best_J']:.3f}",
             "-" if r["reach_iterations"] is None else r["reach_iterations"],
             "-" if r["reach_seconds"] is None else f"{r['reach_seconds']:.2f}",
             f"{r['ratio_p01']:.3f}", f"{r['ratio_p99']:.3f}", f"{r['min_angle']:.1f}",
             f"{r['seconds']:.1f}") for r in rows]
