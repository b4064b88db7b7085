"""A large closed surface at speed (issue 31, ``--only surface``): a graded torus.

The turbine blade of vtk-data (a closed surface of 99,519 nodes) stands behind the
case, but the bench reads no file: a torus (major radius 1, minor 0.4) with
``nu x nv`` nodes on a parameter grid graded along the major circle (node spacing
varying by ``GRADING`` around it, so the default target is the uniform ``1`` and the run
has to move the nodes) and jittered by ``JITTER`` of a step, consistently oriented
triangles, written to a temporary VTU and run as ``preshape optimize IN OUT`` with
defaults (``api.optimize_file``, each size in a fresh process).

Per size it reports the set-up seconds (record 0), the seconds per iteration after the
first (and their solve and line-search parts), the line-search trials of the first
iteration and per iteration after it, the iterations and stop reason
with defaults, the whole run's wall seconds (read, set-up, descent, OUT and the
summary's figures), the peak RSS of the process, the largest distance of a node of OUT
from the smooth reconstruction (a new one through the input nodes) and from the exact
torus, both relative to the bounding-box diagonal (issue 31 asks for 1e-4).

Sizes: ``1e5`` (500 x 200 nodes); ``--large`` adds ``1e6`` (1580 x 632).
Run alone: ``PYTHONPATH=. .venv/bin/python bench/surface.py [--large]``.
"""

from __future__ import annotations

import multiprocessing
import resource
import sys
import tempfile
import time
from pathlib import Path

MAJOR, MINOR = 1.0, 0.4
#: Largest over smallest node spacing along the major circle.
GRADING = 3.0
JITTER = 0.1
SIZES = {"1e5": (500, 200), "1e6": (1580, 632)}
HEADER = ("case", "nodes", "setup s", "s/iter", "solve", "line srch", "trials 1st",
          "trials/it", "iter", "stop", "total s", "peak MB", "off recon.", "off torus")


def torus_mesh(nu: int, nv: int, seed: int = 0):
    """Nodes (nu nv, 3) and triangles (2 nu nv, 3), outward oriented, of the graded
    torus (module docstring)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    # u spacing ~ 1 + a cos(u): largest / smallest = (1 + a) / (1 - a) = GRADING.
    a = (GRADING - 1.0) / (GRADING + 1.0)
    s = np.arange(nu) / nu * 2 * np.pi
    u_of = lambda t: t + a * np.sin(t)  # noqa: E731  (u' = 1 + a cos t)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    u = u_of(s[i] + rng.uniform(-JITTER, JITTER, i.shape) * 2 * np.pi / nu)
    v = (j + rng.uniform(-JITTER, JITTER, j.shape)) * 2 * np.pi / nv
    ring = MAJOR + MINOR * np.cos(v)
    points = np.stack([ring * np.cos(u), ring * np.sin(u), MINOR * np.sin(v)], axis=-1)
    node = lambda p, q: (p % nu) * nv + q % nv  # noqa: E731
    corners = node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)
    p, q, r, t = (c.ravel() for c in corners)
    cells = np.concatenate([np.column_stack([p, q, r]), np.column_stack([p, r, t])])
    return points.reshape(-1, 3), cells


def torus_distance(x):
    """Distances (n,) of points x (n, 3) from the exact torus."""
    import numpy as np

    return np.abs(np.hypot(np.hypot(x[:, 0], x[:, 1]) - MAJOR, x[:, 2]) - MINOR)


def run_size(size: str) -> dict:
    """One default run of the torus of ``size`` (in a fresh process)."""
    import numpy as np

    from preshape_cli import api
    from preshape_cli.domain.reconstruction import reconstruction
    from preshape_cli.io.mesh_file import MeshFile
    from preshape_cli.io.read import read_mesh
    from preshape_cli.io.write import write_mesh
    from preshape_cli.options import Options, Problem

    points, cells = torus_mesh(*SIZES[size])
    records = []
    with tempfile.TemporaryDirectory() as tmp:
        path, out = Path(tmp) / "torus.vtu", Path(tmp) / "out.vtu"
        write_mesh(path, MeshFile(None, points, [("triangle", cells)]), points, {}, {})
        start = time.perf_counter()
        summary = api.optimize_file(path, out, Problem(), Options(),
                                    callback=records.append, notify=lambda text: None)
        total = time.perf_counter() - start
        moved = read_mesh(out).points
    diagonal = float(np.linalg.norm(np.ptp(points, axis=0)))
    # Measured afresh (the run's own shape_deviation is 0 by construction for the points
    # its projector returned): a new reconstruction through the input nodes.
    fresh = reconstruction(points, cells, Problem().feature_angle)
    off_reconstruction = float(fresh.project(moved)[1].max())
    later = [b.seconds - a.seconds for a, b in zip(records[1:], records[2:])]
    rest = records[2:]
    mean = lambda values: float(np.mean(values)) if len(values) else float("nan")  # noqa: E731
    return {"case": f"torus-{size}", "nodes": len(points), "cells": len(cells),
            "setup_seconds": records[0].seconds,
            "seconds_per_iteration": mean(later),
            "solve_per_iteration": mean([r.solve_seconds for r in rest]),
            "line_search_per_iteration": mean([r.line_search_seconds for r in rest]),
            "first_trials": records[1].line_search_trials if len(records) > 1 else 0,
            "trials_per_iteration": mean([r.line_search_trials for r in rest]),
            "iterations": summary.iterations, "stop_reason": summary.stop_reason,
            "target_met": summary.target_met, "total_seconds": total,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "off_reconstruction": off_reconstruction / diagonal,
            "off_torus": float(torus_distance(moved).max()) / diagonal}


def run_in_fresh_process(size: str) -> dict:
    context = multiprocessing.get_context("spawn")
    with context.Pool(1, maxtasksperchild=1) as pool:
        return pool.apply(run_size, (size,))


def table_row(r: dict) -> tuple:
    return (r["case"], r["nodes"], f"{r['setup_seconds']:.1f}",
            f"{r['seconds_per_iteration']:.2f}", f"{r['solve_per_iteration']:.2f}",
            f"{r['line_search_per_iteration']:.2f}", r["first_trials"],
            f"{r['trials_per_iteration']:.1f}", r["iterations"],
            r["stop_reason"], f"{r['total_seconds']:.1f}", f"{r['peak_rss_mb']:.0f}",
            f"{r['off_reconstruction']:.1e}", f"{r['off_torus']:.1e}")


def surface_section(say, format_table, large: bool = False) -> list[dict]:
    """Print and return the large-surface benchmark (module docstring)."""
    rows = []
    for size in ("1e5", "1e6") if large else ("1e5",):
        print(f"  running torus-{size} ...", file=sys.stderr, flush=True)
        rows.append(run_in_fresh_process(size))
    say()
    say(f"large surface (issue 31): a torus R={MAJOR:g}, r={MINOR:g}, node spacing graded"
        f" x{GRADING:g} around it, jitter {JITTER:.0%}, `preshape optimize` defaults;"
        " s/iter after the first; total = the whole run with OUT and the summary; off"
        " recon./torus = largest node distance from the smooth reconstruction / the exact"
        " torus over the bounding-box diagonal (issue 31: 1e-4)")
    say(format_table([table_row(r) for r in rows], header=HEADER))
    return rows


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench import format_table

    surface_section(print, format_table, large="--large" in sys.argv)
