"""The typed description of a run: the problem (:class:`Problem`) and the descent's
parameters (:class:`Options`), importable without numpy (fast CLI start).

Each field carries its own help text, range or choices and its section of the help
(:func:`option`); the dataclasses validate themselves in ``__post_init__`` from that
metadata, and the command line generates its click options from the same metadata, so a
default or a range is written once for the CLI and the API alike. A bad value raises
:class:`OptionError`, a ``PreshapeError`` that names the option (exit code 2, as click's
usage errors).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from preshape_cli.errors import OptionError
from preshape_cli.options.choices import (
    AUTO_GAUSS_NEWTON_NODES,
    AUTO_GAUSS_NEWTON_NODES_3D,
    BACKENDS,
    BOUNDARY_MODES,
    COMPONENTS,
    DEFAULT_MIN_ANGLE,
    GRADED_METRIC,
    GRADED_SPREAD,
    HESSIAN_NORMS,
    METHODS,
    MIN_ANGLE_RULES,
    MONITOR_COMBINE,
    MONITORS,
    PROJECTIONS,
    RATIO_BARRIER_SHARE,
    RECOVERIES,
    SOLVER_CHOICES,
    STEP_RULES,
    TARGET_RESOLUTIONS,
    WORST_CELLS,
)
from preshape_cli.options.spec import NON_NEGATIVE, POSITIVE, Validated, flag_name, option


@dataclass(frozen=True)
class Problem(Validated):
    """What to track: the target, the tracked part of the mesh and how the mesh moves.

    ``target`` is an expression for q (default uniform) in x, y, z and the input mesh's
    node density ``g`` and cell size ``h`` (:class:`~preshape_cli.targets.target.RelativeTarget`);
    ``size`` an expression for a target cell size instead (q = size^-k); ``target_field``
    a point or cell field of the mesh used as q, or with ``target_mesh`` the field of
    that background mesh (its only scalar point field when not named). At most one of
    ``target``, ``size`` and ``target_field``/``target_mesh`` is given. ``surface``
    selects a tagged surface (3D) or curve (2D) to track inside the hold-all mesh.
    ``projection`` defaults to ``cad`` when a ``geometry`` file is given, else ``mesh``.
    ``boundary="fixed"`` is the paper's method.
    """

    target: str | None = option(
        None, "Target node density q, normalised on the mesh [default: 1, uniform; g, IN's"
              " own density, when IN is graded: its cell sizes spread by more than"
              f" {GRADED_SPREAD:g} between their 1st and 99th percentiles]: an expression in"
              " x, y, z and in IN's node density g and cell size h (relative targets, e.g."
              " g*(1+3*exp(-(x**2+y**2)/0.05)) refines by 4 near the origin).",
        metavar="EXPR", objects=True, group="Target")
    size: str | None = option(
        None, "Target cell size instead of a density (q = size^-k, k the cell dimension): an"
              " expression in x, y, z, h and g, e.g. h*(1+x) or minimum(h, 0.05).",
        metavar="EXPR", group="Target")
    target_field: str | None = option(
        None, "Use field NAME of IN (or of --target-mesh) as q: point data, or cell data"
              " averaged to the nodes.", metavar="NAME", group="Target")
    target_mesh: str | os.PathLike | None = option(
        None, "Background mesh whose field (--target-field NAME, or its only scalar point"
              " field) is q, interpolated P1 in its cells.", metavar="FILE", path=True,
              group="Target")
    monitor: str | None = option(
        None, "Target from a solution field: KIND:FIELD, KIND one of"
              f" {', '.join(MONITORS)}, FIELD a point field of IN (or of --target-mesh;"
              " default: the only scalar point field): gradient 1+A|grad u|/max, hessian"
              " 1+A||H||/max, arclength sqrt(1+A|grad u|^2), huang"
              " (1+||H||/a)^(2k/(k+4)) with a from Huang's integral condition; derivatives"
              " recovered with --recovery (docs/monitors.md).", metavar="KIND:FIELD",
        group="Target")
    intensity: float | None = option(
        None, "Intensity A of --monitor [default: 5 for gradient and hessian, 1 for"
              " arclength; huang has none].", **POSITIVE, metavar="A", group="Target")
    recovery: str = option(
        "l2", "--monitor: recover grad u and its Hessian by L2 projection (lumped or"
              " consistent mass) or by Zienkiewicz-Zhu patch recovery (zz).",
        choices=RECOVERIES, group="Target")
    smoothing: int = option(0, "--monitor: smoothing passes over the recovered derivatives.",
                            **NON_NEGATIVE, metavar="N", group="Target")
    hessian_norm: str = option("frobenius", "--monitor hessian, huang: the matrix norm of H.",
                               choices=HESSIAN_NORMS, group="Target")
    monitor_combine: str = option(
        "max", "--monitor on a vector field: combine the components' monitors by max or"
               " sum.", choices=MONITOR_COMBINE, group="Target")
    transfer_fields: str | None = option(
        None, "Interpolate these point fields of IN (comma-separated NAMES, or all: every"
              " floating-point one) at the new node positions, P1 in IN's cells, and write"
              " them to OUT so that a solver can restart there; cell fields are carried"
              " unchanged.", metavar="NAMES|all", group="Output")
    target_resolution: str = option(
        "exact", "exact: track the target as it is (cell integrals refined where it varies"
                 " within cells); cell: track its projection on IN's cells (a P1 field, mass"
                 " kept), for targets sharper than any node count can follow (a ring or"
                 " front thinner than the cells). The reported equidistribution is against"
                 " the target as given.", choices=TARGET_RESOLUTIONS, group="Target")
    surface: str | None = option(
        None, "Track this surface (3D) or curve (2D): a physical group name or number,"
              " or FIELD:VALUE of a cell-data tag; the rest of the mesh is the hold-all.",
        metavar="NAME", group="Geometry and boundaries")
    component: str = option(
        "tangential", "Surfaces: tangential keeps the shape; full distorts it; normal alone"
                      " is a minimal-surface (Plateau) flow.", choices=COMPONENTS,
                      group="Geometry and boundaries")
    projection: str | None = option(
        None, "Put tracked (and sliding boundary and interface) nodes back onto the smooth"
              " reconstruction through the input nodes (smooth), the input triangulation"
              " (polygon; mesh is an alias), the --geometry (cad), or nowhere (none,"
              " tracked surfaces) [default: cad with --geometry, else smooth].",
        choices=PROJECTIONS, group="Geometry and boundaries")
    geometry: str | os.PathLike | None = option(
        None, "CAD geometry (.geo, .step, .brep, .msh with its model) of the tracked"
              " surface, or of a volume mesh's boundaries and interfaces: sliding nodes are"
              " put back onto it.",
        metavar="FILE", path=True, group="Geometry and boundaries")
    mu: float = option(1.0, "Lamé parameter of the metric (volume meshes).", **POSITIVE,
                       group="Metric")
    mu_max: float = option(30.0, "Hold-all: Lamé parameter on the tracked surface.",
                           **POSITIVE, group="Metric")
    mu_min: float = option(5.0, "Hold-all: Lamé parameter on the outer boundary.", **POSITIVE,
                           group="Metric")
    boundary: str = option(
        "slide", "Volume meshes: let boundary nodes slide along the boundary (in 3D"
                 " along feature lines too; corners stay), or keep them all fixed (the"
                 " paper).", choices=BOUNDARY_MODES, group="Geometry and boundaries")
    feature_angle: float = option(
        30.0, "With --boundary slide: boundary turning by more than this (degrees) is a"
              " feature: a corner that stays (2D), a feature line its nodes slide along"
              " (3D). A tracked surface or curve keeps the nodes of its creases (turning"
              " by more) fixed.", low=0.0, high=180.0, group="Geometry and boundaries")
    geometry_tolerance: float = option(
        5e-4, "With --projection smooth: curved boundary and interface facets whose smooth"
              " reconstruction leaves the facet by more than FRACTION of the mesh's"
              " bounding-box diagonal are too coarse to slide on; their nodes stay fixed.",
        low=0.0, metavar="FRACTION", group="Geometry and boundaries")
    regions: str = option(
        "auto", "Volume meshes: the integer cell tags that split the mesh into regions"
                " (materials) whose interfaces are kept: auto (gmsh physical and"
                " geometrical tags, medit:ref, CellEntityIds, skfem:s:NAME, ...), none, or"
                " FIELD[,FIELD] of cell data.", metavar="auto|none|FIELD",
                group="Geometry and boundaries")
    interfaces: str = option(
        "slide", "Volume meshes: nodes on interfaces between regions (and on tagged curves"
                 " or surfaces inside the domain) slide along them, or stay fixed.",
        choices=BOUNDARY_MODES, group="Geometry and boundaries")

    def __post_init__(self) -> None:
        super().__post_init__()
        given = [flag_name(name) for name in ("target", "size", "target_field", "target_mesh",
                                              "monitor") if getattr(self, name) is not None]
        if "--target-mesh" in given and "--monitor" in given:
            given.remove("--target-mesh")  # the monitor's field is the background mesh's
        if "--target-mesh" in given and "--target-field" in given:
            given.remove("--target-field")  # it names the background mesh's field
        if len(given) > 1:
            raise OptionError(f"give either {given[0]} or {given[1]}, not both")
        self._check_monitor()
        if self.projection == "cad" and self.geometry is None:
            raise OptionError("--projection cad needs --geometry FILE"
                              " (.geo, .step, .brep, .msh)")

    def _check_monitor(self) -> None:
        """``monitor`` is KIND[:FIELD] with a known KIND, and ``intensity`` fits it."""
        if self.monitor is None:
            if self.intensity is not None:
                raise OptionError("--intensity applies to --monitor: give --monitor KIND:FIELD")
            return
        kind = self.monitor_parts[0]
        if kind not in MONITORS:
            raise OptionError(f"monitor (--monitor) must be KIND or KIND:FIELD with KIND one"
                              f" of {', '.join(MONITORS)}, not {self.monitor!r}")
        if self.intensity is not None and MONITORS[kind] is None:
            raise OptionError(f"--monitor {kind} has no intensity (its scale comes from"
                              " Huang's integral condition), drop --intensity")

    @property
    def monitor_parts(self) -> tuple[str, str | None]:
        """``monitor`` split into its kind and its field name (None: not given)."""
        kind, _, name = (self.monitor or "").partition(":")
        return kind.strip(), name.strip() or None

    @property
    def has_target(self) -> bool:
        """Whether a target was given (``target``, ``size``, ``target_field``,
        ``target_mesh`` or ``monitor``), rather than the default one."""
        return any(getattr(self, name) is not None
                   for name in ("target", "size", "target_field", "target_mesh", "monitor"))

    @property
    def resolved_projection(self) -> str:
        """Where sliding and tracked nodes are put back: ``projection`` (``mesh`` read
        as ``polygon``), by default ``cad`` with a geometry, else ``smooth``."""
        if self.projection is not None:
            return "polygon" if self.projection == "mesh" else self.projection
        return "cad" if self.geometry is not None else "smooth"


@dataclass(frozen=True)
class Options(Validated):
    """Parameters of the descent, preshape's defaults.

    The paper's plain descent is ``method="gradient", step_rule="paper"`` (each line
    search starts at ``step`` = c = 0.01).

    ``shape_weight`` is the weight beta of the angle term
    (:class:`~preshape_cli.terms.shape.AngleShape`) added to the density term, and
    ``min_angle`` its threshold theta0 in degrees (None: ``DEFAULT_MIN_ANGLE`` by cell
    dimension, i.e. 30 for triangles and no term on tetrahedra); ``shape_weight=0`` is
    the paper's objective.
    """

    alpha_le: float = option(0.02, "Weight of the elasticity term of the metric.", **POSITIVE,
                             group="Metric")
    alpha_l2: float = option(1.0, "Weight of the L2 term of the metric.", **POSITIVE,
                             group="Metric")
    step: float = option(0.01, "First trial step c of the line search.", **POSITIVE, group="Method")
    step_rule: str = option(
        "adaptive", "adaptive: next trial is twice the last step; paper: always start at c.",
        choices=STEP_RULES, group="Method")
    method: str = option(
        "auto", "gradient: the paper's descent along -U; lbfgs: quasi-Newton on top of it;"
                " gauss-newton: Gauss-Newton steps damped by the metric (Levenberg-Marquardt);"
                " auto (the same with --backend serial and petsc): gauss-newton with"
                " --shape-weight > 0 for"
                f" triangle meshes in the plane of up to {AUTO_GAUSS_NEWTON_NODES:,} nodes"
                " and for tetrahedral meshes (with or without a tracked surface) of up to"
                f" {AUTO_GAUSS_NEWTON_NODES_3D:,}, lbfgs otherwise (summary key method).",
        choices=METHODS, group="Method")
    gtol: float = option(1e-3, "Stop when ||U||_L2 <= gtol * ||U_0||_L2.", **NON_NEGATIVE,
                         group="Method")
    ftol: float = option(
        1e-3, "Stop when J fell by <= ftol per iteration (relative, over the last 5).",
        **NON_NEGATIVE, group="Method")
    max_iter: int = option(100, "Iteration cap (exit code 6 when reached).", **NON_NEGATIVE,
                           group="Method")
    solver: str = option("auto", "Linear solver for the metric system.",
                         choices=SOLVER_CHOICES, group="Metric")
    metric_update: int = option(
        0, "Re-assemble the metric on the current mesh every N iterations (1: every"
           " iteration, as in the paper; 0: the input mesh's metric, factorised once).",
        **NON_NEGATIVE, group="Metric")
    graded_metric: str = option(
        "auto", "Weight the metric per cell by the input's node density (stiffness g,"
                " mass g^(1+2/k)), so that graded meshes descend as uniform ones do; auto:"
                f" when the input's cell sizes spread by more than {GRADED_SPREAD:g} between"
                " their 1st and 99th percentiles (summary key graded_metric).",
        choices=GRADED_METRIC, group="Metric")
    shape_weight: float = option(
        100.0, "Weight beta of the angle term added to J: it pushes up angles below"
               " --min-angle (0: the paper's J, density only).", **NON_NEGATIVE, group="Quality")
    min_angle: float | None = option(
        None, "Threshold of the angle term: corner angles of triangles, dihedral angles"
              " of tetrahedra [default: 30 for triangles; tetrahedra: no angle term"
              " unless given].", low=0.0, high=90.0, low_open=True, high_open=True,
        metavar="DEGREES", group="Quality")
    min_angle_rule: str = option(
        "auto", "fixed: the angle term keeps --min-angle; lower: start there and lower it"
                " by 5 degrees (never below the angle floor + 3) each time the angle term"
                " holds the density back with the target missed by more than 1.5 x"
                " --tolerance; auto: lower for triangle meshes in the plane with --backend"
                " serial and no --min-angle given, fixed otherwise.",
        choices=MIN_ANGLE_RULES, group="Quality")
    angle_floor: float | None = option(
        None, "Quality floor: no step takes the smallest angle (triangle corners,"
              " dihedral angles of tetrahedra) below min(the input's smallest, DEGREES)"
              " (0: off) [default: 15 for triangles, 10 for tetrahedra; without a"
              " target, the input's smallest itself; off with --shape-weight 0"
              " --boundary fixed, the paper's problem].", low=0.0,
        high=90.0, high_open=True, metavar="DEGREES", group="Quality")
    radius_ratio_floor: float | None = option(
        None, "Quality floor: no step takes the smallest radius ratio below FRACTION"
              " times the input's (0: off) [default: 0.5; 1 without a target; off with"
              " --shape-weight 0 --boundary fixed].", low=0.0, high=1.0, metavar="FRACTION",
              group="Quality")
    radius_ratio_barrier: float = option(
        0.7, "A barrier in J pushes up radius ratios (triangles, tetrahedra) below"
             " FRACTION times the input's smallest, so that the descent goes around the"
             " radius-ratio floor"
             " instead of stopping at it (weight"
             f" {RATIO_BARRIER_SHARE:g} x --shape-weight; 0: off).",
        low=0.0, high=1.0, metavar="FRACTION", group="Quality")
    measure_weight: float = option(
        1e5, "Weight w of the term 1/2 w (dV / V)^2 in J, V the domain's area/volume:"
             " it keeps V while boundary nodes slide on curves, where spacing them anew"
             " changes the mesh's polygon (0: off).",
        **NON_NEGATIVE, group="Geometry and boundaries")
    tolerance: float = option(
        0.10, "The target counts as met when the carried density ratio's 1st..99th"
              " percentiles"
              " lie in [1 - TOL, 1 + TOL] (summary key target_met).", low=0.0, high=1.0,
        low_open=True, high_open=True, group="Target")
    holdall_shape_weight: float = option(
        1e-3, "Surfaces in a hold-all: weight of a mean-ratio shape term on the hold-all"
              " cells, which keeps them from collapsing next to the surface.", **NON_NEGATIVE,
              group="Quality")
    untangle: bool = option(
        False, "Untangle a folded input first (cells folded over a neighbour): move its"
               " nodes until none is folded, keeping boundaries, regions and features,"
               " then track the density from the untangled mesh (what preshape repair"
               " does; summary keys folded_before, folded_after).", group="Quality")
    worst_cells: str = option(
        "auto", "improve: raise the worst cells first (preshape repair's worst-cell stage:"
                " the p-mean of the mean ratio, boundaries, regions and features kept),"
                " then track the density from there, so that the quality floor protects"
                " the raised angles; keep: track from IN as it is; auto: improve a"
                " tetrahedral mesh (no tracked surface) whose smallest dihedral angle is"
                " below the angle floor's default cap of 10 degrees, with the shape terms"
                " on, no --min-angle and --backend serial (triangle meshes' angle term"
                " raises their worst angles itself); keep otherwise (summary key"
                " worst_cells).", choices=WORST_CELLS, group="Quality")
    step_growth: float = option(2.0, "Adaptive step rule: next trial = growth * last step.",
                                low=1.0, cli=False, group="Method")
    armijo: float = option(1e-4, "Armijo constant of the sufficient decrease.",
                           low=0.0, high=1.0, low_open=True, high_open=True, cli=False,
                           group="Method")
    max_trials: int = option(40, "Line search: step halvings before giving up.", low=1,
                             cli=False, group="Method")
    volume_floor: float = option(
        1e-3, "Steps that shrink a cell below this fraction of its input measure are refused.",
        low=0.0, high=1.0, high_open=True, cli=False, group="Quality")
    memory: int = option(10, "L-BFGS: number of stored pairs.", **NON_NEGATIVE, cli=False,
                         group="Method")
    linear_rtol: float | None = option(
        None, "Relative residual of the iterative metric solves (--solver cg, amg, and"
              " --backend petsc) and of Gauss-Newton's iterative solves [default: 1e-6"
              " for cg, 1e-4 for amg and petsc; Gauss-Newton's inexact CG (--solver auto"
              " in 3D, --backend petsc): 1e-4..1e-2, tighter as the gradient falls].",
        low=0.0, high=1.0, low_open=True, high_open=True, metavar="RTOL", group="Metric")
    backend: str = option(
        "serial", "serial: this process; petsc: the same descent on PETSc over MPI, run as"
                  " mpiexec -n P preshape optimize ... --backend petsc (make mpi installs it).",
        choices=BACKENDS, group="Parallel")
    parallel_output: bool = option(
        False, "With --backend petsc: write OUT (.pvtu) as one .vtu piece per rank instead"
               " of gathering the mesh on rank 0.", group="Parallel")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.backend == "petsc" and self.untangle:
            raise OptionError("--untangle runs in one process only: use --backend serial,"
                              " or preshape repair first")
        if self.backend == "petsc" and self.worst_cells == "improve":
            raise OptionError("--worst-cells improve runs in one process only: use"
                              " --backend serial, or preshape repair first")
        if self.backend == "petsc" and self.min_angle_rule == "lower":
            raise OptionError("--min-angle-rule lower runs in one process only: use"
                              " --backend serial")

    def _planar_serial(self, cells: int, dim: int) -> bool:
        """Whether the angle rule's ``auto`` takes the planar choice: a triangle mesh
        (``cells`` = 3 vertices) in the plane (``dim`` 2) with the serial backend."""
        return self.backend == "serial" and cells == 3 and dim == 2

    def method_for(self, cells: int, nodes: int, dim: int,
                   metric_cells: int | None = None) -> str:
        """The method a descent runs: ``method``, or for ``auto`` (the same on both
        backends) Gauss-Newton with the shape terms on, on a planar triangle mesh of at most
        :data:`AUTO_GAUSS_NEWTON_NODES` ``nodes``, or in 3D on a tetrahedral mesh or a
        surface in a tetrahedral hold-all (``metric_cells`` = 4 vertices; default
        ``cells``) of at most :data:`AUTO_GAUSS_NEWTON_NODES_3D`, else L-BFGS. (Density
        only, where the quality floor stops both, as on the disk with a hole, L-BFGS
        gets further; on a standalone surface Gauss-Newton's lower J changed gmsh
        t13's enclosed volume by -1.3e-3 against L-BFGS's -6.9e-4.)"""
        if self.method != "auto":
            return self.method
        if self.shape_weight <= 0:
            return "lbfgs"
        if cells == 3 and dim == 2:
            return "gauss-newton" if nodes <= AUTO_GAUSS_NEWTON_NODES else "lbfgs"
        tetrahedral = dim == 3 and cells in (3, 4) and (metric_cells or cells) == 4
        return ("gauss-newton" if tetrahedral and nodes <= AUTO_GAUSS_NEWTON_NODES_3D
                else "lbfgs")

    def lowers_min_angle(self, cells: int, dim: int) -> bool:
        """Whether the angle rule lowers the threshold: ``lower``, or ``auto`` with the
        default threshold (no ``min_angle`` given) on a planar triangle mesh with the
        serial backend (not on tracked surfaces: there lowered angles let the
        triangles cut the curved parts, and the enclosed volume changes more)."""
        return self.min_angle_rule == "lower" or (
            self.min_angle_rule == "auto" and self.min_angle is None
            and self._planar_serial(cells, dim))

    def angle_threshold(self, k: int) -> float | None:
        """theta0 in degrees of the angle term on k-simplices, or None: no angle term."""
        if self.shape_weight <= 0 or k < 2:  # segments (curves) have no angles
            return None
        return DEFAULT_MIN_ANGLE.get(k) if self.min_angle is None else self.min_angle


def split_keywords(keywords: dict) -> tuple[Problem, Options]:
    """The :class:`Problem` and :class:`Options` of a flat keyword dict (API calls);
    an unknown keyword is an :class:`OptionError` that lists the known ones."""
    problem_names, option_names = Problem.field_names(), Options.field_names()
    unknown = sorted(set(keywords) - set(problem_names) - set(option_names))
    if unknown:
        raise OptionError(f"unknown option{'s' if len(unknown) > 1 else ''}"
                          f" {', '.join(unknown)}; known: "
                          f"{', '.join(sorted(problem_names + option_names))}")
    return (Problem(**{k: v for k, v in keywords.items() if k in problem_names}),
            Options(**{k: v for k, v in keywords.items() if k in option_names}))
