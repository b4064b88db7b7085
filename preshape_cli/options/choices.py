"""The choices and constants that options name: each option's choices, the thresholds the
help texts quote, the monitors. No numpy.
"""

from __future__ import annotations

#: An input is graded when its cell size ratio against a uniform density spreads by more
#: than this between its 1st and 99th percentiles (gmsh t4 11.6, NACA0012 7e3, gmsh t5
#: 8e5; an unrefined gmsh mesh about 2.5, the paper's distorted square 5.2).
GRADED_SPREAD = 10.0


#: The barrier's weight relative to the angle term's ``--shape-weight``.
RATIO_BARRIER_SHARE = 0.3


STEP_RULES = ("adaptive", "paper")


#: ``auto``: :meth:`Options.method_for` picks one of the others per problem.
METHODS = ("auto", "lbfgs", "gradient", "gauss-newton")


#: ``auto`` takes Gauss-Newton on triangle meshes in the plane up to this many nodes
#: (its direct factors; beyond, L-BFGS): with the shape terms on, on the disk with a
#: hole, NACA0012, the paper's squares and mmg's dom2d it converges in several times
#: fewer iterations than L-BFGS.
AUTO_GAUSS_NEWTON_NODES = 25_000
#: ... and on tetrahedral meshes (with or without a tracked surface) up to this many
#: nodes (its inexact CG solves): the sample cube and the sphere in the cube
#: (``bench/methods.py``), cubes of 1e5 and 1e6 tetrahedra
#: (``bench/bench.py``'s ``tet-*-defaults``) and a 2e5-tetrahedron artery end at a
#: lower J in a third to a tenth of L-BFGS's iterations, in about the same time or
#: less; larger meshes were not measured.
AUTO_GAUSS_NEWTON_NODES_3D = 200_000


SOLVER_CHOICES = ("auto", "direct", "cg", "amg")


#: ``petsc``: the same descent on PETSc over MPI (:mod:`preshape_cli.parallel`), run as
#: ``mpiexec -n P preshape optimize ... --backend petsc``.
BACKENDS = ("serial", "petsc")


COMPONENTS = ("tangential", "full", "normal")


#: ``smooth``: the reconstruction through the input nodes (:mod:`.reconstruct`);
#: ``polygon`` (alias ``mesh``): the input triangulation or polyline.
PROJECTIONS = ("smooth", "polygon", "mesh", "cad", "none")


BOUNDARY_MODES = ("fixed", "slide")


#: ``lower``: the angle threshold is lowered in steps while it holds the density back
#: (:mod:`preshape_cli.solve.angle_rule`).
MIN_ANGLE_RULES = ("auto", "fixed", "lower")

#: ``improve``: repair's worst-cell stage runs before the density tracking
#: (:func:`preshape_cli.run.repair.wants_worst_cell_stage` says when ``auto`` does).
WORST_CELLS = ("auto", "improve", "keep")


GRADED_METRIC = ("auto", "on", "off")
#: ``cell``: the target's projection on the input's cells (:mod:`preshape_cli.targets.resolved`).
TARGET_RESOLUTIONS = ("exact", "cell")


#: ftol compares J with its value this many iterations back (per-iteration average).
FTOL_WINDOW = 5


#: Threshold (degrees) of the angle term when ``min_angle`` is None, by cell dimension k:
#: corner angles of triangles (2D meshes and surfaces). Tetrahedra (k = 3) have none, so
#: the term is off on them unless ``min_angle`` is given (it bounds their dihedral
#: angles): a dihedral threshold raises the smallest dihedral angle at about the same
#: density ratio, but makes the run much longer.
DEFAULT_MIN_ANGLE = {2: 30.0}


#: The threshold when the target is a monitor of a solution field (``--monitor``,
#: ``adapt``) and ``min_angle`` is None: a fixed 20 degrees on triangles. On the
#: manufactured problems of docs/monitors.md it lowers the P1 error of the hessian
#: monitor's meshes (movement's Helmholtz demo: 0.00625 -> 0.00524; a Gaussian on 20 x
#: 20: 0.585 -> 0.435 of the uniform mesh's).
MONITOR_MIN_ANGLE = {2: 20.0}


#: Monitors from a solution field (:mod:`preshape_cli.targets.monitors`), with the
#: intensity each takes when ``intensity`` is None (None: it has none).
MONITORS = {"gradient": 5.0, "hessian": 5.0, "arclength": 1.0, "huang": None}


#: Derivative recovery (:mod:`preshape_cli.targets.recovery`): L2 projection with the
#: lumped or the consistent mass matrix, Zienkiewicz-Zhu patch recovery.
RECOVERIES = ("l2", "l2-consistent", "zz")


HESSIAN_NORMS = ("frobenius", "spectral")


MONITOR_COMBINE = ("max", "sum")
