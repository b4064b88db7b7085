"""What a run reports: :class:`RunSummary` (the --json summary and the last line) from a result."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from preshape_cli.metric.graded import uses_graded_metric
from preshape_cli.options import Options
from preshape_cli.solve.angle_rule import angle_term_holds
from preshape_cli.solve.floor import smallest_angle
from preshape_cli.solve.outcome import OptimizeResult, StopReason
from preshape_cli.terms.objective import density_weight


@dataclass
class RunFacts:
    """What every run's summary starts with: IN and OUT, the mesh's size, the iterations
    and why they stopped (``StopReason`` value)."""

    input: str
    output: str
    nodes: int
    cells: int
    iterations: int
    stop_reason: str


@dataclass
class RunSummary(RunFacts):
    """What ``preshape optimize --json`` prints for one mesh (``as_dict``), with the
    result and the last line of the run (``message``).

    ``density_ratio_*`` are percentiles of the carried density ratio (what J measures:
    the input's node density carried with the nodes, against the target);
    ``cell_size_ratio_*`` those of OUT's own node density against the target (what
    ``preshape quality --target`` measures)."""

    converged: bool
    J0: float
    J: float
    density_ratio_p01: float
    density_ratio_p50: float
    density_ratio_p99: float
    cell_size_ratio_p01: float
    cell_size_ratio_p50: float
    cell_size_ratio_p99: float
    min_quality_before: float
    min_quality_after: float
    inverted_cells: int
    shape_deviation: float
    #: The largest distance of a sliding (or tracked) node from the input polygon or
    #: triangulation: how far the smooth reconstruction or the geometry took it.
    polygon_deviation: float
    volume_change: float
    region_change: float
    regions: int
    interface_facets: int
    feature_nodes: int
    #: Among the feature nodes: those held because their curved boundary or interface
    #: is too coarse to slide on (``--geometry-tolerance``).
    coarse_boundary_nodes: int
    #: 3D: boundary and interface nodes that slide along feature lines.
    feature_line_nodes: int
    seconds: float
    exit_code: int
    series: str | None = None
    #: Whether density_ratio_p01..p99 lie in [1 - tolerance, 1 + tolerance].
    target_met: bool = False
    tolerance: float = Options.default("tolerance")
    #: What holds the density back when the target is not met: "angle_floor"
    #: (--angle-floor), "radius_ratio_floor" (--radius-ratio-floor), "angle_term"
    #: (--min-angle, --shape-weight); empty otherwise.
    held_back_by: list[str] = field(default_factory=list)
    #: Smallest angle (degrees) of the tracked cells: triangle corners, dihedral angles
    #: of tetrahedra (None for curves).
    min_angle_before: float | None = None
    min_angle_after: float | None = None
    #: Whether the metric was weighted for a graded input (``--graded-metric``).
    graded_metric: bool = False
    #: The method that ran (``--method``, ``auto`` resolved).
    method: str = ""
    #: The density term of J (its weight included) at IN and at OUT: what J0 and J say
    #: of the density alone, without the shape terms (equal to them with
    #: ``--shape-weight 0`` on a mesh with straight boundaries); the last line names it
    #: when it differs from J in the digits it prints.
    density_J0: float = float("nan")
    density_J: float = float("nan")
    #: With ``--untangle``: the cells of IN folded over a neighbour, and of the untangled
    #: mesh the tracking started from (None without it, not in the JSON).
    folded_before: int | None = None
    folded_after: int | None = None
    #: With the worst-cell stage (``--worst-cells``): the smallest angle (dihedral for
    #: tetrahedra) of IN and of the mesh the tracking started from, the stage's
    #: iterations, and ``kept`` when the stage did not raise it and IN was tracked as it
    #: is (None without the stage).
    worst_cells: dict | None = None
    #: The equidistribution of IN and OUT with accurate cell integrals of the target
    #: (:mod:`preshape_cli.terms.equidistribution`): max Q / min Q and std Q / mean Q of
    #: Q_K = int_K q / int_{K_0} g over the tracked cells (1 and 0 when the node density
    #: follows q).
    equidistribution_max_min_before: float = float("nan")
    equidistribution_max_min_after: float = float("nan")
    equidistribution_std_mean_before: float = float("nan")
    equidistribution_std_mean_after: float = float("nan")
    #: The largest max q / min q within one tracked cell of OUT (its vertices and
    #: sub-cell points): above 2 the target is sharper than the cells.
    target_cell_variation: float = float("nan")
    #: The density term at OUT (weight included) with the plain degree-2 rule in every
    #: cell and with accurate cell integrals: the last line names them when they
    #: differ by more than 10%.
    density_J_plain: float = float("nan")
    density_J_accurate: float = float("nan")
    #: ``--target-resolution``: ``cell`` when the descent tracked the target's projection on
    #: IN's cells (the figures above measure the target as given).
    target_resolution: str = "exact"
    #: MPI ranks of a ``--backend petsc`` run (None: serial, not in the JSON).
    ranks: int | None = None
    #: Whether ``min_angle_*`` are dihedral angles (tetrahedra), for the last line.
    dihedral: bool = field(default=False, repr=False)
    #: The notes of the run, as the CLI prints them on stderr before the last line
    #: (what the target is when none was given, what the format cannot store, ...).
    notes: list[str] = field(default_factory=list)
    result: OptimizeResult | None = field(default=None, repr=False)

    def as_dict(self) -> dict:
        """The JSON object: every field but ``result`` and ``dihedral`` (and ``series``,
        ``ranks``, the folded counts and ``worst_cells`` if none), then ``message``, the
        last line; non-finite numbers become None."""
        out = {f.name: getattr(self, f.name) for f in fields(self)
               if f.name not in ("result", "dihedral")}
        for name in ("series", "ranks", "folded_before", "folded_after", "worst_cells"):
            if out[name] is None:
                del out[name]
        out["message"] = self.message
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in out.items()}

    @property
    def quality_change(self) -> str:
        """The worst cell of IN and OUT, for the last line: the smallest angle (or
        dihedral angle) and the smallest radius ratio, before -> after."""
        ratio = (f"smallest radius ratio {self.min_quality_before:.3f} ->"
                 f" {self.min_quality_after:.3f}")
        if self.min_angle_before is None:
            return ratio
        kind = "dihedral angle" if self.dihedral else "angle"
        return (f"smallest {kind} {self.min_angle_before:.1f} -> {self.min_angle_after:.1f}"
                f" deg, {ratio}")

    @property
    def message(self) -> str:
        """The last line of a run: why it stopped, after how many iterations, J0 -> J,
        whether the target is met (carried density ratio p1..p99 against the tolerance
        band), the worst cell before -> after (``quality_change``: what a run without a
        target changes), what holds the density back and which option trades it, the
        output."""
        reason = StopReason(self.stop_reason)
        low, high = 1.0 - self.tolerance, 1.0 + self.tolerance
        band = (f"carried density ratio p1..p99 {_ratio(self.density_ratio_p01)}.."
                f"{_ratio(self.density_ratio_p99)} {'within' if self.target_met else 'outside'}"
                f" [{low:.2f}, {high:.2f}]")
        whole = f"{self.J0:.4e} -> {self.J:.4e}"
        term = f"{self.density_J0:.4e} -> {self.density_J:.4e}"
        density = "" if term == whole else f" (the density term {term})"
        parts = [f"{reason.text} after {self.iterations} iterations, J {whole}{density}",
                 f"target {'met' if self.target_met else 'not met'}: {band}"]
        parts += [self.quality_change] + [HELD_BACK[name] for name in self.held_back_by]
        if self.folded_before is not None:
            parts.insert(0, f"untangled first: folded cells {self.folded_before} ->"
                            f" {self.folded_after}")
        if self.worst_cells is not None:
            w = self.worst_cells
            parts.insert(0, "worst cells kept: the worst-cell stage did not raise the"
                            f" smallest angle {w['min_angle_before']:.1f} deg" if w["kept"]
                         else f"worst cells improved first: smallest angle"
                              f" {w['min_angle_before']:.1f} -> {w['min_angle_after']:.1f} deg")
        if self.sharp_target:
            parts.append(self.sharp_clause)
        return "; ".join(parts) + f"; wrote {self.output}"

    @property
    def sharp_target(self) -> bool:
        """Whether the target is sharper than the cells: it varies by more than
        ``CELL_VARIATION`` within a cell, or the density term with the plain rule and
        with accurate cell integrals differ by more than ``J_DISAGREEMENT``."""
        from preshape_cli.terms.equidistribution import CELL_VARIATION, J_DISAGREEMENT

        plain, accurate = self.density_J_plain, self.density_J_accurate
        return bool(self.target_cell_variation > CELL_VARIATION
                    or abs(plain - accurate) > J_DISAGREEMENT * abs(accurate))

    @property
    def sharp_clause(self) -> str:
        """The last line's clause on a target sharper than the cells."""
        return (f"the target varies by a factor {self.target_cell_variation:.3g} within a"
                f" cell (the density term at OUT {self.density_J_plain:.4e} with the plain"
                f" rule, {self.density_J_accurate:.4e} with accurate cell integrals);"
                " equidistribution with accurate cell integrals: max/min"
                f" {self.equidistribution_max_min_before:.3g} ->"
                f" {self.equidistribution_max_min_after:.3g}, std/mean"
                f" {self.equidistribution_std_mean_before:.3g} ->"
                f" {self.equidistribution_std_mean_after:.3g}" + (
                    "; tracked at the cell size (--target-resolution cell)"
                    if self.target_resolution == "cell" else
                    "; for a target no node count can follow, --target-resolution cell"
                    " tracks it resolved at the cell size"))


def _ratio(value: float) -> str:
    """A density ratio for the last line: 3 decimals (comparable with the band), or 4
    significant digits far from 1."""
    return f"{value:.3f}" if 0.01 <= value < 100 else f"{value:.4g}"


#: The clause of the last line for each entry of ``RunSummary.held_back_by``.
HELD_BACK = {
    "angle_floor": "the angle floor holds the density back: lower it with --angle-floor"
                   " DEGREES (0: off)",
    "radius_ratio_floor": "the radius-ratio floor holds the density back: lower it with"
                          " --radius-ratio-floor FRACTION (0: off)",
    "angle_term": "the angle term holds the density back: trade it with a lower"
                  " --min-angle or --shape-weight",
}


def held_back_by(result: OptimizeResult, target_met: bool) -> list[str]:
    """The names of ``HELD_BACK`` that apply to ``result`` (none if the target is met)."""
    if target_met:
        return []
    d = result.diagnosis
    names = []
    if d.get("angle_floor_refusals", 0) > 0:
        names.append("angle_floor")
    if d.get("radius_ratio_floor_refusals", 0) > 0:
        names.append("radius_ratio_floor")
    if angle_term_holds(d):
        names.append("angle_term")
    return names


def summarize(result: OptimizeResult, inputs: Path, output: Path, seconds: float,
              series: str | None = None) -> RunSummary:
    """The summary of ``result``, optimized from ``inputs`` into ``output``."""
    per_cell = result.cell_fields()
    ratio = per_cell["density_ratio"]
    last = result.history[-1]
    tolerance = (result.options or Options()).tolerance
    p01, p99 = (float(v) for v in np.percentile(ratio, [1, 99]))
    met = bool(1.0 - tolerance <= p01 and p99 <= 1.0 + tolerance)
    cells = result.problem.tracked_cells
    accurate = accurate_figures(result)
    reason = result.stop_reason
    if reason.converged and reason is not StopReason.STATIONARY and unresolved(accurate):
        reason = StopReason.UNRESOLVED
    angles = (None, None) if cells.shape[1] < 3 else (
        smallest_angle(result.problem.points0, cells), smallest_angle(result.points, cells))
    return RunSummary(
        input=str(inputs), output=str(output), nodes=int(len(result.points)),
        cells=int(len(result.problem.tracked_cells)), iterations=result.iterations,
        stop_reason=reason.value, converged=reason.converged,
        J0=result.J0, J=result.J,
        density_J0=density_weight(result.problem) * result.problem.density.value(
            result.problem.points0),
        density_J=density_weight(result.problem) * result.problem.density.value(result.points),
        density_ratio_p01=p01,
        density_ratio_p50=float(np.percentile(ratio, 50)),
        density_ratio_p99=p99,
        **dict(zip(("cell_size_ratio_p01", "cell_size_ratio_p50", "cell_size_ratio_p99"),
                   (float(v) for v in np.percentile(
                       result.problem.cell_size_ratio(result.points), [1, 50, 99])))),
        min_quality_before=result.history[0].min_quality,
        min_quality_after=float(per_cell["radius_ratio"].min()),
        inverted_cells=last.inverted_cells, shape_deviation=last.shape_deviation,
        polygon_deviation=result.problem.polygon_deviation(result.points),
        volume_change=last.volume_change, region_change=last.region_change,
        **result.problem.constraint_counts(), seconds=seconds,
        exit_code=reason.exit_code, series=series, target_met=met,
        tolerance=tolerance, held_back_by=held_back_by(result, met),
        min_angle_before=angles[0], min_angle_after=angles[1],
        dihedral=cells.shape[1] == 4,
        graded_metric=uses_graded_metric(result.problem, result.options or Options()),
        method=(result.options or Options()).method_for(
            cells.shape[1], len(result.points), result.points.shape[1],
            result.problem.metric_cells.shape[1]),
        **accurate, result=result)


def accurate_figures(result: OptimizeResult) -> dict:
    """The summary's equidistribution fields, ``target_cell_variation`` and
    ``density_J_plain`` / ``density_J_accurate`` (:mod:`preshape_cli.terms.equidistribution`)."""
    from preshape_cli.terms.density import refinable
    from preshape_cli.terms.equidistribution import (
        cell_variation,
        figures,
        plain_and_accurate_j,
        ratios,
    )

    problem, points = result.problem, result.points
    density, cells = problem.density, problem.tracked_cells
    target = getattr(problem, "given_target", None) or density.target
    out = {}
    for when, at in (("before", problem.points0), ("after", points)):
        for name, value in figures(ratios(problem.points0, at, cells, density.g,
                                          target)).items():
            out[f"equidistribution_{name}_{when}"] = value
    plain, accurate = plain_and_accurate_j(density, points)
    weight = density_weight(problem)
    # A field, relative or callable target keeps the plain rule (refinable), and off
    # the input's cells (a tracked surface's moved triangles) it has no values to
    # sample: no variation within cells is reported for it.
    variation = cell_variation(points, cells, target) if refinable(target) else math.nan
    out.update(target_cell_variation=variation,
               density_J_plain=weight * plain, density_J_accurate=weight * accurate,
               target_resolution="exact" if target is density.target else "cell")
    return out


def unresolved(accurate: dict) -> bool:
    """Whether a converged run must not say so: its target is sharper than the cells
    (:attr:`RunSummary.sharp_target`'s test) and the accurate equidistribution did not
    improve (neither max/min nor std/mean fell)."""
    from preshape_cli.terms.equidistribution import CELL_VARIATION, J_DISAGREEMENT

    plain, exact = accurate["density_J_plain"], accurate["density_J_accurate"]
    sharp = (accurate["target_cell_variation"] > CELL_VARIATION
             or abs(plain - exact) > J_DISAGREEMENT * abs(exact))
    improved = (accurate["equidistribution_max_min_after"]
                < accurate["equidistribution_max_min_before"]
                or accurate["equidistribution_std_mean_after"]
                < accurate["equidistribution_std_mean_before"])
    return sharp and not improved
