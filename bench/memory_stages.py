"""Peak and resident memory per rank at the stages of a ``--backend petsc`` run.

``mpiexec -n P .venv-mpi/bin/python bench/memory_stages.py [--cells 1e5] [--iter 2]
[--backend petsc|serial]`` writes the jittered Kuhn cube of ``bench/scaling.py`` (rank 0,
to a temporary .vtu), runs it with the scaling bench's target and prints, for every
rank, each stage's peak RSS (``VmHWM``, reset at the stage's start through
``/proc/self/clear_refs``; a stage's peak includes the stages inside it) and its RSS
after, in MiB. Stages: reading, the problem, the partition (``Layout.build``), the
objective, the quality floor, the metric's set-up, the first J and gradient, each
``represent`` (assembly, GAMG set-up, solve), each ``advance`` (line search), each record.
"""

from __future__ import annotations

import argparse
import functools
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = "1+0.5*sin(2*pi*x)*cos(2*pi*y)"


def status() -> tuple[float, float]:
    """(peak RSS, RSS) of this process in MiB."""
    fields = dict(line.split(":", 1) for line in open("/proc/self/status")
                  if line.startswith(("VmHWM", "VmRSS")))
    return tuple(int(fields[k].split()[0]) / 1024 for k in ("VmHWM", "VmRSS"))


def reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as handle:
        handle.write("5")


class Stages:
    """Records (label, peak MiB, RSS after MiB) of wrapped calls, nested correctly."""

    def __init__(self):
        self.rows, self.stack = [], []

    def wrap(self, owner, name: str, label: str) -> None:
        original = getattr(owner, name)

        @functools.wraps(original)
        def wrapped(*args, **kwargs):
            peak = status()[0]
            if self.stack:
                self.stack[-1] = max(self.stack[-1], peak)
            reset_peak()
            self.stack.append(0.0)
            try:
                return original(*args, **kwargs)
            finally:
                inner, after = status()
                inner = max(inner, self.stack.pop())
                self.rows.append((label, inner, after))
                if self.stack:
                    self.stack[-1] = max(self.stack[-1], inner)
                reset_peak()
        setattr(owner, name, wrapped)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=float, default=1e5)
    parser.add_argument("--iter", type=int, default=2)
    parser.add_argument("--backend", default="petsc")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT / "bench"))
    sys.path.insert(0, str(ROOT))
    from preshape_cli import api, mesh_io
    from preshape_cli.descent import Descent

    rank, size, comm = 0, 1, None
    if args.backend == "petsc":
        from mpi4py import MPI

        from preshape_cli.parallel import descent as pdescent
        from preshape_cli.parallel import partition

        comm = MPI.COMM_WORLD
        rank, size = comm.rank, comm.size
    stages = Stages()
    stages.wrap(api, "prepare", "problem (prepare)")
    if comm:
        stages.wrap(partition.Layout, "build", "partition (Layout.build)")
        cls = pdescent.ParallelDescent
    else:
        cls = Descent
    for name, label in (("__init__", "descent set-up (all below)"),
                        ("build_objective", "objective"), ("build_floor", "quality floor"),
                        ("build_metric", "metric set-up"), ("evaluate", "J and gradient"),
                        ("represent", "represent (assemble, AMG, solve)"),
                        ("advance", "advance (line search)"), ("record", "record")):
        stages.wrap(cls, name, label)
    folder = tempfile.mkdtemp() if rank == 0 else None
    folder = comm.bcast(folder, root=0) if comm else folder
    mesh = str(Path(folder) / "cube.vtu")
    if rank == 0:
        import meshio

        from bench import cube_mesh

        points, cells = cube_mesh(max(2, round((args.cells / 6) ** (1 / 3))))
        meshio.write(mesh, meshio.Mesh(points, [("tetra", cells)]))
        del points, cells
    if comm:
        comm.Barrier()
    reset_peak()
    if comm:  # read on rank 0 only and broadcast, as the CLI does
        from preshape_cli.parallel.comm import session

        mesh = session().from_root(lambda: mesh_io.read_mesh(mesh))
    else:
        mesh = mesh_io.read_mesh(mesh)
    stages.rows.append(("read" + (" (rank 0) + broadcast" if comm else ""), *status()))
    api.optimize(mesh, target=TARGET, gtol=0.0, ftol=0.0, max_iter=args.iter,
                 backend=args.backend)
    rows = comm.gather(stages.rows, root=0) if comm else [stages.rows]
    if rank == 0:
        print(f"{args.backend}, {size} rank(s), {args.cells:.0e} cells: peak / after, MiB")
        for i, (label, _, _) in enumerate(rows[0]):
            cells = "  ".join(f"{r[i][1]:7.0f} /{r[i][2]:7.0f}" for r in rows)
            print(f"{label:36} {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
