"""Feature lines of a 3D boundary: nodes that slide along them.

In 3D the boundary and interface patches of :class:`~preshape_cli.domain.boundary.BoundarySlider`
meet along *feature edges* (where the boundary turns by more than the feature angle,
where patches with different tags or an interface and the boundary meet, Medit
``Ridges``). They form lines: a node with exactly two feature edges, turning by at most
the feature angle between them, and not held for another reason (required, coarse, on
a fixed boundary) is a *line node* and slides along its line; the other nodes of
feature edges (corners where three or more lines meet, line ends, sharp turns) stay.

For a line node i with line neighbours a, b the admissible part of a nodal vector is

    P_i v_i = (v_i . t_i) t_i,   t_i = (x_b - x_a) / |x_b - x_a|,

and after each step it goes back to the closest point of its own line: the smooth
curve through the line's input nodes (cubic Hermite,
:mod:`preshape_cli.domain.reconstruction.curves`;
a straight line stays straight), the input polyline, or the CAD curves it lies on.
A line whose reconstruction leaves its chords by more than ``geometry_tolerance`` of
the mesh's extent is too coarse to slide on: its nodes stay.
"""

from __future__ import annotations

import math

import numpy as np

from preshape_cli.domain.cad import CAD_TOLERANCE
from preshape_cli.domain.reconstruction import reconstruction
from preshape_cli.domain.surface import SurfaceProjector
from preshape_cli.geometry.simplices import bounding_box_diagonal, unit
from preshape_cli.geometry.topology import connected_components


class FeatureLines:
    """The sliding nodes of the feature lines (module docstring).

    Parameters
    ----------
    points0 : (N, 3) input nodes.
    edges : (R, 2) feature edges (any order, duplicates allowed).
    held : (N,) bool, nodes that stay whatever the lines are.
    feature_angle : degrees; a line turning by more at a node stops there.
    projection : ``"smooth"``, ``"polygon"`` or ``"cad"`` (with ``cad``).
    cad : a :class:`~preshape_cli.domain.cad.CadProjector` for ``"cad"``.
    tolerance : the coarse-line limit, a fraction of the bounding-box diagonal.

    Attributes
    ----------
    nodes : (L,) sorted line nodes; ``neighbours`` (L, 2) their two line neighbours;
    ``line`` (L,) the line (0 .. n_lines-1) each belongs to; ``coarse`` (N,) bool: nodes
    of lines too coarse to slide on.
    """

    def __init__(self, points0: np.ndarray, edges: np.ndarray, held: np.ndarray,
                 feature_angle: float, projection: str = "smooth", cad=None,
                 tolerance: float = 0.0):
        n = len(points0)
        self.points0, self.projection, self.cad = points0, projection, cad
        self.extent = bounding_box_diagonal(points0)
        edges = np.unique(np.sort(np.asarray(edges, dtype=np.int64).reshape(-1, 2), axis=1),
                          axis=0)
        edges = edges[edges[:, 0] != edges[:, 1]]
        self.edges = edges
        degree = np.bincount(edges.ravel(), minlength=n)
        # the two neighbours of each node of degree 2: the other ends of its edges
        ends = np.concatenate([edges, edges[:, ::-1]])
        ends = ends[np.argsort(ends[:, 0], kind="stable")]
        start = np.concatenate([[0], np.cumsum(np.bincount(ends[:, 0], minlength=n))])
        two = np.flatnonzero(degree == 2)
        nb = np.stack([ends[start[two], 1], ends[start[two] + 1, 1]], axis=1)
        cos_turn = np.einsum("nd,nd->n", unit(points0[two] - points0[nb[:, 0]]),
                             unit(points0[nb[:, 1]] - points0[two]))
        line_node = np.zeros(n, dtype=bool)
        line_node[two[cos_turn >= math.cos(math.radians(feature_angle))]] = True
        line_node &= ~held
        # lines: edges joined through line nodes
        shared = ends[line_node[ends[:, 0]]]  # (node, other) rows at line nodes
        first = np.searchsorted(edges[:, 0] * n + edges[:, 1],
                                np.sort(shared, axis=1) @ np.array([n, 1]))
        pairs = first.reshape(-1, 2) if len(first) else np.zeros((0, 2), dtype=np.int64)
        self.n_lines, self.edge_line = connected_components(len(edges), pairs[:, 0],
                                                            pairs[:, 1])
        self._projectors: dict[int, object] = {}
        self._constant: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.coarse = np.zeros(n, dtype=bool)
        if projection != "polygon":
            self._mark_coarse(tolerance)
            line_node &= ~self.coarse
        self.nodes = np.flatnonzero(line_node)
        rows = np.searchsorted(two, self.nodes)
        self.neighbours = nb[rows]
        key = np.sort(np.stack([self.nodes, self.neighbours[:, 0]], axis=1), axis=1)
        self.line = self.edge_line[np.searchsorted(edges[:, 0] * n + edges[:, 1],
                                                   key @ np.array([n, 1]))]

    def projector(self, line: int):
        """Closest-point projector onto one line (built lazily; module docstring)."""
        if line not in self._projectors:
            segments = self.edges[self.edge_line == line]
            if self.projection == "cad":
                self._projectors[line] = self.cad.patch(
                    self.points0[np.unique(segments)], CAD_TOLERANCE * self.extent,
                    curves=True)
            elif self.projection == "smooth":
                self._projectors[line] = reconstruction(self.points0, segments)
            else:
                self._projectors[line] = SurfaceProjector(self.points0, segments)
        return self._projectors[line]

    def _mark_coarse(self, tolerance: float) -> None:
        """Mark (``coarse``) the nodes of lines whose smooth curve leaves a chord by more
        than ``tolerance`` times the bounding-box diagonal."""
        limit = tolerance * self.extent
        for line in range(self.n_lines):
            curve = (self.projector(line) if self.projection == "smooth" else
                     reconstruction(self.points0, self.edges[self.edge_line == line]))
            offset = curve.flat_offset()
            if offset.max(initial=0.0) > limit:
                self.coarse[self.edges[self.edge_line == line].ravel()] = True

    def tangential(self, out: np.ndarray, points: np.ndarray) -> None:
        """Replace the rows of the line nodes of ``out`` (N, 3) by their part along the
        line, ``(v . t) t`` with t from the line neighbours at ``points``."""
        t = unit(points[self.neighbours[:, 1]] - points[self.neighbours[:, 0]])
        v = out[self.nodes]
        out[self.nodes] = np.einsum("nd,nd->n", v, t)[:, None] * t

    def project(self, out: np.ndarray) -> None:
        """Put the line nodes of ``out`` (N, 3) onto their lines, in place. A coordinate
        that all of a line's input nodes share (an axis-aligned edge of a box) is kept
        exactly: the projection reproduces it only to rounding (0.7499999999999999 for
        0.75), and a mesh's flat sides should stay where they are to the bit."""
        for line in np.unique(self.line):
            nodes = self.nodes[self.line == line]
            out[nodes] = self.projector(int(line)).project(out[nodes])[0]
            axes, values = self.constant_coordinates(int(line))
            out[np.ix_(nodes, axes)] = values

    def constant_coordinates(self, line: int) -> tuple[np.ndarray, np.ndarray]:
        """The axes (k,) on which all input nodes of ``line`` share one coordinate, and
        those coordinates (k,) (kept lazily per line)."""
        if line not in self._constant:
            ends = self.points0[np.unique(self.edges[self.edge_line == line])]
            axes = np.flatnonzero(np.all(ends == ends[0], axis=0))
            self._constant[line] = (axes, ends[0, axes])
        return self._constant[line]

    def curved_nodes(self) -> np.ndarray:
        """The line nodes (sorted) of lines whose input nodes are not on one straight
        line (to 1e-12 of their extent): only there does sliding change a volume."""
        curved = np.zeros(len(self.nodes), dtype=bool)
        for line in np.unique(self.line):
            ends = self.points0[np.unique(self.edges[self.edge_line == line])]
            spread = np.linalg.svd(ends - ends.mean(axis=0), compute_uv=False)
            curved[self.line == line] = spread[1] > 1e-12 * spread[0]
        return self.nodes[curved]

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distances (L,) of the line nodes from their lines."""
        out = np.zeros(len(self.nodes))
        for line in np.unique(self.line):
            pick = self.line == line
            out[pick] = self.projector(int(line)).project(points[self.nodes[pick]])[1]
        return out


def crease_lines(points: np.ndarray, cells: np.ndarray, feature_angle: float,
                 held: np.ndarray, edges: np.ndarray | None = None):
    """The crease lines of a tracked surface (triangles in 3D) whose nodes slide along
    them, as a :class:`~preshape_cli.domain.features.FeatureLines` on the crease edges
    (straight: the smooth patches make a crease a straight edge of both its triangles),
    or None (no crease, or not a surface of triangles). ``held`` (N,) nodes stay;
    ``edges``: :func:`crease_edges` if already found."""

    if cells.shape[1] != 3 or points.shape[1] != 3:
        return None
    edges = crease_edges(points, cells, feature_angle) if edges is None else edges
    if not len(edges):
        return None
    lines = FeatureLines(points, edges, held, feature_angle, projection="polygon")
    return lines if len(lines.nodes) else None


def crease_edges(points: np.ndarray, cells: np.ndarray, feature_angle: float) -> np.ndarray:
    """The edges (R, 2) of triangles ``cells`` (M, 3) in 3D whose two facet normals turn
    by more than ``feature_angle`` degrees, or that more than two triangles share."""
    from preshape_cli.geometry.normals import corner_normals

    _, feature = corner_normals(points, cells, feature_angle)
    return np.stack([cells[feature], np.roll(cells, -1, axis=1)[feature]], axis=1)


def crease_nodes(points: np.ndarray, cells: np.ndarray, feature_angle: float,
                 edges: np.ndarray | None = None) -> np.ndarray:
    """The nodes (n,) on the creases of a tracked surface (triangles in 3D: an edge whose
    two facet normals turn by more than ``feature_angle`` degrees, or a non-manifold
    edge) or curve (segments: a node where the curve turns by more). Those not inside a
    crease line (:func:`crease_lines`) stay fixed: sliding freely, a node leaves its
    crease and the cells across it cut the corner (with a uniform target, gmsh t13's
    remeshed part loses a visible share of its volume that way). ``edges``:
    :func:`crease_edges` if already found."""
    if cells.shape[1] == 3 and points.shape[1] == 3:
        return np.unique(crease_edges(points, cells, feature_angle) if edges is None
                         else edges)
    if cells.shape[1] != 2:
        return np.zeros(0, dtype=np.int64)
    ends = cells.reshape(-1)
    order = np.argsort(ends, kind="stable")
    two = np.flatnonzero(np.bincount(ends, minlength=len(points)) == 2)
    first = np.searchsorted(ends[order], two)
    segments = order[np.stack([first, first + 1])] // 2  # (2, n): the two at each node
    others = cells[segments].sum(axis=2) - two  # their other ends, either orientation
    before, after = points[two] - points[others[0]], points[others[1]] - points[two]
    cos_turn = np.einsum("nd,nd->n", before, after) / (
        np.linalg.norm(before, axis=1) * np.linalg.norm(after, axis=1))
    return two[cos_turn < math.cos(math.radians(feature_angle))]
