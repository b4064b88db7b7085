"""The tracking problem: what the descent needs, independent of where the mesh came from.

:class:`TrackingProblem` holds the input mesh X0, the tracked and metric cells, the
fixed nodes, mu, the target and, for surfaces, the projection back onto the shape;
``volume`` and ``surface`` build it and check the input cells first.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from preshape_cli.domain.boundary import BoundarySlider
from preshape_cli.domain.features import crease_edges, crease_lines, crease_nodes
from preshape_cli.domain.reconstruction import reconstruction
from preshape_cli.domain.surface import (
    SurfaceProjector,
    check_surface,
    enclosed_measure,
    facet_distance,
    is_closed,
    node_normals,
    split_component,
)
from preshape_cli.geometry.simplices import (
    IterateCache,
    bounding_box_diagonal,
    map_rows,
    orientation_ratio,
    reference_orientation,
    signed_cell_volumes,
)
from preshape_cli.geometry.topology import boundary_point_mask
from preshape_cli.metric.surface_mu import laplace_mu
from preshape_cli.options import Problem
from preshape_cli.options.spec import check_value
from preshape_cli.problem.checks import check_input_cells
from preshape_cli.targets.density import initial_density
from preshape_cli.targets.target import Target, check_target_on_mesh
from preshape_cli.terms.density import DensityTracking


@dataclass
class TrackingProblem:
    """What the descent needs, independent of where the mesh came from.

    points0 : (N, d) the input mesh X0 (the model manifold).
    tracked_cells : (M, k+1) cells on which the density is tracked.
    metric_cells : (Mh, k'+1) cells on which the metric lives (the hold-all volume,
        or the tracked cells themselves).
    fixed : (N,) bool, nodes with zero displacement.
    mu : (Mh,) Lamé parameter per metric cell.
    target : the un-normalised target q.
    component : for surfaces, which part of the derivative drives the descent.
    projector : for surfaces, ``project(x) -> (closest, distance)`` onto the shape
        the tracked nodes are put back on after every step, or None.
    """

    points0: np.ndarray
    tracked_cells: np.ndarray
    metric_cells: np.ndarray
    fixed: np.ndarray
    mu: np.ndarray
    target: Target
    component: str = "tangential"
    projector: object | None = None
    slider: BoundarySlider | None = None
    #: Volume meshes: the :class:`~preshape_cli.domain.regions.Regions` of the tracked cells
    #: (None: one region).
    regions: object | None = None
    #: Whether the target is the default one (no target given): then nobody asked for a
    #: density, and the quality floor keeps the input's worst cell (:mod:`.floor`).
    default_target: bool = False
    #: Whether q is a monitor of a solution field (``--monitor``, :func:`adapt`): the
    #: angle term's default threshold is then ``MONITOR_MIN_ANGLE``.
    from_monitor: bool = False
    #: The density term on the tracked cells, with g from the input mesh.
    density: DensityTracking = field(init=False)
    #: Cells whose orientation and volume the line search guards, and their input
    #: orientations (the metric cells, plus the tracked cells of a surface in a hold-all).
    check_cells: list[np.ndarray] = field(init=False)
    references: list[np.ndarray] = field(init=False)
    #: The orientation ratios of the check cells at the last frozen iterate: the line
    #: search's check and the record of an accepted step ask for the same points.
    orientations: IterateCache = field(init=False, repr=False, default_factory=IterateCache)
    #: Surfaces only (None otherwise): the tracked nodes, a projector onto the input
    #: triangulation, what shape deviation is measured against, whether the surface is
    #: closed and the measure it encloses at the input (NaN if open).
    surface_nodes: np.ndarray | None = field(init=False, default=None)
    input_surface: SurfaceProjector | None = field(init=False, default=None)
    shape_reference: object | None = field(init=False, default=None)
    closed: bool = field(init=False, default=False)
    enclosed0: float = field(init=False, default=float("nan"))
    #: Tracked surfaces and curves: the nodes held on their creases (:func:`crease_nodes`).
    creases: np.ndarray | None = field(init=False, default=None)
    #: Tracked surfaces: the :class:`~preshape_cli.domain.features.FeatureLines` of their
    #: creases, whose nodes slide along them (None: none).
    crease_lines: object | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        g = initial_density(self.points0, self.tracked_cells)
        self.density = DensityTracking(self.points0, self.tracked_cells, g, self.target)
        self.check_cells = [self.metric_cells]
        if self.is_surface and self.tracked_cells is not self.metric_cells:
            self.check_cells.append(self.tracked_cells)
        self.references = [reference_orientation(self.points0, c) for c in self.check_cells]
        if self.is_surface:
            self.surface_nodes = np.unique(self.tracked_cells)
            self.input_surface = SurfaceProjector(self.points0, self.tracked_cells)
            self.shape_reference = self.input_surface
            self.closed = is_closed(self.tracked_cells)
            if self.closed:
                self.enclosed0 = enclosed_measure(self.points0, self.tracked_cells)

    @property
    def is_surface(self) -> bool:
        return self.tracked_cells.shape[1] == self.points0.shape[1]

    @classmethod
    def volume(cls, points0: np.ndarray, cells: np.ndarray, target: Target,
               mu: float = Problem.default("mu"), boundary: str = Problem.default("boundary"),
               feature_angle: float = Problem.default("feature_angle"), regions=None,
               interfaces: str = Problem.default("interfaces"), projection: str = "smooth",
               geometry_tolerance: float = Problem.default("geometry_tolerance"),
               cad=None, folded: bool = False):
        """A volume mesh (triangles in 2D, tetrahedra in 3D).

        ``boundary="fixed"`` keeps every boundary node in place (the paper);
        ``"slide"`` lets boundary nodes move along the boundary and puts them back onto
        the input boundary after each step, with feature nodes (corners, and edges
        where the boundary turns by more than ``feature_angle`` degrees) fixed.
        ``regions`` (a :class:`~preshape_cli.domain.regions.Regions`) adds its interfaces as
        internal boundaries: their nodes slide on them (``interfaces="slide"``, also with
        ``boundary="fixed"``) or stay (``"fixed"``). Sliding nodes are put back onto the
        ``smooth`` reconstruction through the input nodes of their patch, or onto its
        ``polygon`` (the input facets); with ``smooth``, nodes of curved facets whose
        reconstruction leaves them by more than ``geometry_tolerance`` of the mesh size
        stay (:meth:`BoundarySlider._coarse_nodes`); ``cad`` (a
        :class:`~preshape_cli.domain.cad.CadProjector`, with ``projection="cad"``) puts them onto
        the exact geometry instead (and is the problem's ``projector``, to be closed).
        ``folded`` lets folded cells through (a mesh to untangle, :mod:`.untangle`).
        """
        for name, value in (("boundary", boundary), ("interfaces", interfaces)):
            check_value(name, value, str, Problem.metadata(name))
        check_input_cells(points0, cells, folded=folded)
        check_target_on_mesh(target, points0, cells)
        # Nodes no cell refers to are kept where they are (and out of the metric).
        unused = ~np.isin(np.arange(len(points0)), cells)
        slider = None
        if regions is not None and regions.needs_slider(boundary, interfaces):
            slider = BoundarySlider(points0, cells, feature_angle, boundary=boundary,
                                    interfaces=interfaces, projection=projection,
                                    geometry_tolerance=geometry_tolerance, cad=cad,
                                    **regions.slider_arguments())
            fixed = slider.fixed_mask | unused
        elif boundary == "slide":
            slider = BoundarySlider(points0, cells, feature_angle, projection=projection,
                                    geometry_tolerance=geometry_tolerance, cad=cad)
            fixed = slider.fixed_mask | unused
        else:
            fixed = boundary_point_mask(len(points0), cells) | unused
        if regions is not None and slider is None:  # nodes held without a slider
            fixed[regions.held_nodes(interfaces)] = True
        return cls(points0, cells, cells, fixed, np.full(len(cells), float(mu)), target,
                   slider=slider, regions=regions, projector=cad)

    @classmethod
    def surface(cls, points0: np.ndarray, cells: np.ndarray, target: Target,
                holdall: np.ndarray | None = None, mu: float = Problem.default("mu"),
                mu_max: float = Problem.default("mu_max"),
                mu_min: float = Problem.default("mu_min"),
                component: str = Problem.default("component"), projection: str = "mesh",
                projector=None, feature_angle: float = Problem.default("feature_angle")):
        """A surface (triangles in 3D) or curve (segments in 2D) to track.

        With ``holdall`` volume cells the metric lives on them, U = 0 on their outer
        boundary and mu solves Laplace's equation with mu_max on the surface and mu_min
        on the outer boundary (paper, numerical section). Without, the metric lives on
        the surface itself with constant ``mu``. The surface's own boundary (of an open
        surface) stays fixed, and so do its creases (:func:`crease_nodes` at
        ``feature_angle``). ``projection`` puts the tracked nodes back onto the input
        triangulation (``polygon``, alias ``mesh``), its smooth reconstruction
        (``smooth``), onto ``projector`` (``cad``) or nowhere (``none``).
        """
        check_value("component", component, str, Problem.metadata("component"))
        check_value("projection", projection, str, Problem.metadata("projection"))
        check_input_cells(points0, cells)
        check_surface(cells)
        check_target_on_mesh(target, points0, cells)
        fixed = boundary_point_mask(len(points0), cells)
        edges = (crease_edges(points0, cells, feature_angle)
                 if cells.shape[1] == 3 and points0.shape[1] == 3 else None)
        lines = (crease_lines(points0, cells, feature_angle, fixed, edges)
                 if projection in ("smooth", "mesh", "polygon") else None)
        creases = crease_nodes(points0, cells, feature_angle, edges)
        if lines is not None:
            creases = np.setdiff1d(creases, lines.nodes)
        fixed[creases] = True
        if holdall is None:
            metric, mu_cells = cells, np.full(len(cells), float(mu))
            fixed |= ~np.isin(np.arange(len(points0)), cells)
        else:
            check_input_cells(points0, holdall)
            metric = holdall
            outer = boundary_point_mask(len(points0), holdall)
            fixed |= outer | ~np.isin(np.arange(len(points0)), holdall)
            mu_nodes = laplace_mu(points0, holdall, np.unique(cells), np.flatnonzero(outer),
                                  mu_max, mu_min)
            mu_cells = mu_nodes[holdall].mean(axis=1)
        problem = cls(points0, cells, metric, fixed, mu_cells, target, component)
        problem.creases, problem.crease_lines = creases, lines
        if projection in ("mesh", "polygon"):
            problem.projector = problem.input_surface
        elif projection == "smooth":
            problem.projector = problem.shape_reference = reconstruction(points0, cells,
                                                                         feature_angle)
        elif projection == "cad":
            problem.projector = problem.shape_reference = projector
        return problem

    def split(self, gradient: np.ndarray, points: np.ndarray) -> np.ndarray:
        """The part of the nodal derivative that drives the descent: its tangential
        (or normal) part on surfaces, its boundary-tangential part with sliding."""
        if self.slider is not None:
            return self.slider.tangential(gradient, points)
        if not self.is_surface or self.component == "full":
            return gradient
        out = split_component(gradient, self.normals(points), self.component)
        return self.constrain(out, points)

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Unit normals (N, d) that split the derivative: the mesh's node normals, and at
        the tracked nodes that the projector put onto the shape, the shape's own normal
        there. The projection's first-order move is the shape's tangent part of a step,
        so the slope of a step is then the true one; with the mesh's normals, which at
        slivers differ from the shape's by up to 90 degrees (gmsh t13's STL), a
        direction could go up on the shape where its slope promised a decrease."""
        normals = node_normals(points, self.tracked_cells)
        shape = getattr(self.projector, "surface_normals", None)
        if shape is not None and self.surface_nodes is not None:
            on_shape = shape(points[self.surface_nodes])
            if on_shape is not None:
                normals[self.surface_nodes] = on_shape
        return normals

    def constrain(self, direction: np.ndarray, points: np.ndarray) -> np.ndarray:
        """A step direction made admissible: tangential at sliding boundary nodes, along
        the line at the crease nodes of a tracked surface."""
        if self.slider is not None:
            return self.slider.tangential(direction, points)
        if self.crease_lines is None:
            return direction
        out = direction.copy()
        self.crease_lines.tangential(out, points)
        return out

    def project(self, points: np.ndarray) -> np.ndarray:
        """Put the tracked nodes back onto the shape and sliding boundary nodes back onto
        the input boundary (a copy; unchanged when there is neither)."""
        if self.slider is not None:
            return self.slider.project(points)
        if self.projector is None:
            return points
        projected = points.copy()
        projected[self.surface_nodes] = self.projector.project(points[self.surface_nodes])[0]
        if self.crease_lines is not None:
            self.crease_lines.project(projected)
        projected[self.fixed] = self.points0[self.fixed]
        return projected

    def anchor_projection(self) -> None:
        """Call after a line search accepted its last projected trial: the projector
        keeps it as points on the shape that later projections never answer farther
        than (:class:`~preshape_cli.geometry.cell_search.Projections`)."""
        memory = getattr(self.projector, "memory", None)
        if memory is not None:
            memory.anchor()

    def shape_deviation(self, points: np.ndarray) -> tuple[float, float]:
        """Largest distance of a tracked node (volume meshes: a sliding boundary or
        interface node) from the input shape (the CAD model with ``cad`` projection,
        else the input), and the relative change of the enclosed measure (volume
        meshes: of the domain; curves: the area; NaN for an open surface)."""
        if not self.is_surface:
            distance = (float(self.slider.distance(points).max(initial=0.0))
                        if self.slider is not None else 0.0)
            return distance, self.domain_change(points)
        distance = float(self.shape_reference.distance(points[self.surface_nodes]).max())
        if not self.closed:
            return distance, float("nan")
        enclosed = enclosed_measure(points, self.tracked_cells)
        return distance, (enclosed - self.enclosed0) / abs(self.enclosed0)

    @property
    def kept_on_geometry(self) -> bool:
        """Whether sliding or tracked nodes are put back onto a geometry after each step
        (their ``shape_deviation`` must then stay ~0), rather than free to leave it
        (``projection="none"``, or the full/normal component on a surface)."""
        if self.slider is not None:
            return len(self.slider.sliding_nodes) + len(self.slider.line_nodes) > 0
        return self.projector is not None and (not self.is_surface
                                               or self.component == "tangential")

    @property
    def length(self) -> float:
        """The mesh's length scale: its bounding-box diagonal over sqrt(d), 1 for a unit
        square or cube (hold-all included). The descent works in coordinates divided by
        it, so that its defaults do not depend on the units of the mesh."""
        return self.extent / math.sqrt(self.points0.shape[1]) or 1.0

    @functools.cached_property
    def extent(self) -> float:
        """The bounding-box diagonal of the input nodes, of which the geometric
        tolerances (``OFF_GEOMETRY``, ``geometry_tolerance``) are fractions (computed
        once: the descent asks for it, through ``length``, several times a step)."""
        return bounding_box_diagonal(self.points0)

    def polygon_deviation(self, points: np.ndarray) -> float:
        """Largest distance of a sliding boundary or interface node (surfaces: of a
        tracked node) from the input polygon or triangulation it slides on: what the
        smooth reconstruction or the CAD geometry adds on top of the input facets."""
        if self.slider is not None:
            nodes = np.concatenate([self.slider.sliding_nodes, self.slider.line_nodes])
            if not len(nodes):
                return 0.0
            return float(facet_distance(self.points0, self.slider.facets,
                                        points[nodes]).max())
        if not self.is_surface:
            return 0.0
        return float(self.input_surface.distance(points[self.surface_nodes]).max())

    @functools.cached_property
    def signed_volumes0(self) -> np.ndarray:
        """The signed measures of the tracked cells at the input X0, (M,)."""
        return signed_cell_volumes(self.points0, self.tracked_cells)

    def domain_change(self, points: np.ndarray) -> float:
        """Relative change of the measure of a volume mesh's domain, signed."""
        volumes = signed_cell_volumes(points, self.tracked_cells) * np.sign(self.references[0])
        before = float(np.sum(self.density.volumes0))
        return (float(np.sum(volumes)) - before) / before

    def region_change(self, points: np.ndarray) -> float:
        """Largest relative change of a region's area/volume (volume meshes; the whole
        domain without regions), NaN for surfaces."""
        if self.is_surface:
            return float("nan")
        from preshape_cli.domain.regions import region_measure_change

        region = (self.regions.cell_region if self.regions is not None
                  else np.zeros(len(self.tracked_cells), dtype=np.int64))
        return region_measure_change(self.signed_volumes0, points, self.tracked_cells, region)

    def constraint_counts(self) -> dict[str, int]:
        """Regions, interface facets (between regions, and embedded tagged curves or
        surfaces), feature nodes (fixed boundary or interface nodes) and, among them, the
        nodes of curved facets too coarse to slide on of the problem."""
        regions = self.regions
        return {
            "regions": regions.n_regions if regions is not None else 1,
            "interface_facets": (regions.n_interface_facets + regions.n_embedded_facets
                                 if regions is not None else 0),
            "feature_nodes": int(len(self.slider.fixed_nodes)) if self.slider is not None
            else int(len(self.creases)) if self.creases is not None else 0,
            "coarse_boundary_nodes": int(self.slider.coarse_mask.sum())
            if self.slider is not None else 0,
            "feature_line_nodes": int(len(self.slider.line_nodes))
            if self.slider is not None else int(len(self.crease_lines.nodes))
            if self.crease_lines is not None else 0,
        }

    def count_bad_cells(self, points: np.ndarray, floor: float) -> int:
        """Cells inverted (surfaces: flipped) or shrunk to <= floor of their input measure
        (:func:`~preshape_cli.geometry.simplices.orientation_changed`)."""
        ratios = self.orientations.get(points)
        if ratios is None:
            ratios = self.orientations.put(points, [
                map_rows(lambda c, r: orientation_ratio(points, c, r), cells, references)
                for cells, references in zip(self.check_cells, self.references)])
        return int(sum(np.count_nonzero(~(ratio > floor)) for ratio in ratios))

    def density_errors(self, points: np.ndarray) -> np.ndarray:
        """|carried density ratio - 1| per tracked cell."""
        return np.abs(self.density.cell_density_ratio(points) - 1.0)

    def cell_size_ratio(self, points: np.ndarray) -> np.ndarray:
        """The cell size ratio per tracked cell (M,): the node density of the mesh at
        ``points`` as it is (g of that mesh, as for an input) against the target
        normalised on it. The carried density ratio (``density.cell_density_ratio``)
        is what J measures: the input's g transported with the nodes; this one also
        shows ordinary cell-to-cell size variation (a fresh gmsh mesh scores
        0.63..1.61 on it against a uniform target)."""
        own = DensityTracking(points, self.tracked_cells,
                              initial_density(points, self.tracked_cells), self.target)
        return own.cell_density_ratio(points)
