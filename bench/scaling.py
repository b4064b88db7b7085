"""Strong scaling of ``--backend petsc`` (``make bench`` runs it when ``make mpi`` was run).

``bench/scaling.py [--cells 1e5] [--ranks 1 2] [--iter 5] [--methods lbfgs gauss-newton]
[--out FILE]`` writes a cube of Kuhn tetrahedra (``bench.cube_mesh``, jittered) to a
temporary .vtu, runs it serially (``--backend serial``, one process) and under
``mpiexec -n P`` for each P, each for ``--iter`` iterations of each method (L-BFGS and
Gauss-Newton, the same method on both backends) with ``gtol = ftol = 0`` and target
``1+0.5*sin(2*pi*x)*cos(2*pi*y)``, and prints per run: seconds per iteration (the
mean of the records after the first, i.e. without assembly and AMG set-up), the solve
seconds per iteration, the set-up seconds (until record 0: reading, partitioning,
assembly, AMG set-up) and the peak RSS per rank (``ru_maxrss``, max over the ranks).
``--worker`` is the part each rank runs.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = "1+0.5*sin(2*pi*x)*cos(2*pi*y)"
MPIEXEC = ["mpiexec", "-q", "--allow-run-as-root", "--oversubscribe"]


def worker(mesh: str, backend: str, iterations: int, method: str) -> None:
    """One rank: run the case, print one JSON line on rank 0 (per-iteration seconds,
    peak RSS of every rank)."""
    sys.path.insert(0, str(ROOT))
    from preshape_cli.api import optimize

    start = time.perf_counter()
    result = optimize(mesh, target=TARGET, gtol=0.0, ftol=0.0, max_iter=iterations,
                      backend=backend, method=method)
    total = time.perf_counter() - start
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    rank, ranks = 0, [rss]
    if backend == "petsc":
        from mpi4py import MPI

        rank, ranks = MPI.COMM_WORLD.rank, MPI.COMM_WORLD.gather(rss, root=0)
    if rank == 0:
        h = result.history
        steady = [b.seconds - a.seconds for a, b in zip(h[1:], h[2:])]
        print(json.dumps({
            "backend": backend, "ranks": len(ranks), "method": method,
            "cells": int(len(result.problem.tracked_cells)),
            "iterations": result.iterations, "J": result.J, "total_seconds": total,
            "setup_seconds": h[0].seconds, "seconds_per_iteration": sum(steady) / len(steady),
            "solve_seconds": sum(r.solve_seconds for r in h[1:]) / (len(h) - 1),
            "peak_rss_per_rank": max(ranks)}))


def run(mesh: str, backend: str, ranks: int, iterations: int, method: str) -> dict:
    command = [sys.executable, __file__, "--worker", mesh, backend, str(iterations), method]
    if backend == "petsc":
        command = [*MPIEXEC, "-n", str(ranks), *command]
    out = subprocess.run(command, capture_output=True, text=True, check=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1",
                              "OPENBLAS_NUM_THREADS": "1"})
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=float, default=1e5)
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--iter", type=int, default=5)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--methods", nargs="+", default=["lbfgs", "gauss-newton"],
                        choices=["lbfgs", "gauss-newton", "gradient"])
    parser.add_argument("--worker", nargs=4)
    args = parser.parse_args(argv)
    if args.worker:
        worker(args.worker[0], args.worker[1], int(args.worker[2]), args.worker[3])
        return 0
    sys.path.insert(0, str(ROOT / "bench"))
    sys.path.insert(0, str(ROOT))
    import meshio

    from bench import cube_mesh

    n = max(2, round((args.cells / 6) ** (1 / 3)))
    points, cells = cube_mesh(n)
    with tempfile.TemporaryDirectory() as folder:
        mesh = str(Path(folder) / "cube.vtu")
        meshio.write(mesh, meshio.Mesh(points, [("tetra", cells)]))
        rows = []
        for method in args.methods:
            rows.append(run(mesh, "serial", 1, args.iter, method))
            rows += [run(mesh, "petsc", p, args.iter, method) for p in args.ranks]
    print(f"strong scaling: {rows[0]['cells']} tetrahedra, {args.iter} iterations,"
          f" {os.cpu_count()} cores")
    print(f"{'method':12} {'backend':8} {'ranks':>5} {'s/iter':>8} {'solve s':>8}"
          f" {'setup s':>8} {'peak RSS/rank':>14} {'of serial':>9} {'J':>12}")
    for r in rows:
        serial = next(s for s in rows if s["method"] == r["method"]
                      and s["backend"] == "serial")
        print(f"{r['method']:12} {r['backend']:8} {r['ranks']:5d}"
              f" {r['seconds_per_iteration']:8.3f}"
              f" {r['solve_seconds']:8.3f} {r['setup_seconds']:8.2f}"
              f" {r['peak_rss_per_rank'] / 2**30:11.2f} GiB"
              f" {r['peak_rss_per_rank'] / serial['peak_rss_per_rank']:9.2f}"
              f" {r['J']:12.6e}")
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
