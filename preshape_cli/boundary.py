"""Boundary sliding for volume meshes: boundary nodes move along the input boundary.

For a volume mesh (triangles in 2D, tetrahedra in 3D) with cells (M, d+1) the boundary
is the set of facets (F, d) that belong to one cell (segments in 2D, triangles in 3D),
oriented outwards: a facet's normal points away from the opposite vertex of its cell.

*Ridges* are the facets of the boundary facets (nodes in 2D, edges in 3D). A ridge is a
*feature* when it does not join exactly two boundary facets, when the unit normals
n_1, n_2 of its two facets turn by more than ``feature_angle`` (``n_1 . n_2 <
cos(feature_angle)``), or when its two facets carry different ``groups`` tags.
*Patches* are the connected components of boundary facets joined across non-feature
ridges (the smooth pieces of the boundary: the sides of a polygon, the faces of a
cube).

Fixed nodes (displacement 0): the nodes of feature ridges (2D: corners and group
changes; 3D: every node on a feature edge, corners included; nodes on feature edges are
fixed entirely rather than allowed to slide along the edge, to keep the constraint a
per-node projection) and nodes whose boundary facets lie in more than one patch.
Sliding nodes: all other boundary nodes; each belongs to exactly one patch.

With the nodal unit normal n_i (measure-weighted mean of the normals of the facets
around node i, all in its patch), the tangential projection of a nodal vector field is

    P_i v_i = (I - n_i n_i^T) v_i   (sliding),   0 (fixed),   v_i (interior),

and :meth:`BoundarySlider.project` maps each sliding node to its closest point on its
own patch, so a node never crosses a feature edge or corner: on the smooth
reconstruction through the patch's input nodes (``projection = "smooth"``, default:
curved boundaries keep their shape) or on its INPUT facets (``"polygon"``).

*Flat* patches (all facets in one line or plane to 1e-12 of the patch size: the sides
of a polygon, the faces of a box) are projected onto that plane, ``x - ((x - p).n) n``,
one vectorised step for all of them. That is the closest point on the patch for every
point whose projection falls inside it; a node cannot slide past the patch's border
in an accepted step, because the border's nodes are fixed and a boundary facet
through a border node would reverse, inverting its cell.
"""

from __future__ import annotations

import math

import numpy as np

from .geometry import cell_normals, facets
from .reconstruct import SmoothCurve, SmoothSurface, reconstruction
from .surface import SurfaceProjector, node_normals

#: Where sliding nodes of a curved patch are put back: ``smooth`` onto the smooth
#: reconstruction of the patch through its input nodes (:mod:`.reconstruct`),
#: ``polygon`` onto its input facets.
SLIDER_PROJECTIONS = ("smooth", "polygon")


def oriented_boundary_facets(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Boundary facets (F, d) of volume cells (M, d+1), oriented with outward normals.

    Rows are in the order of :func:`geometry.boundary_facets` (sorted unique facets that
    belong to one cell); a row's last two vertices are swapped where the
    :func:`geometry.cell_normals` normal points towards the opposite vertex of its cell.
    """
    k1 = cells.shape[1]
    all_facets = facets(cells)  # (M*k1, k1-1); row m*k1 + i is opposite local vertex i
    _, first, counts = np.unique(all_facets, axis=0, return_index=True, return_counts=True)
    rows = first[counts == 1]
    oriented = all_facets[rows].copy()
    opposite = cells[rows // k1, rows % k1]
    normal = cell_normals(points, oriented)
    inward = np.einsum("fd,fd->f", points[opposite] - points[oriented[:, 0]], normal) > 0
    oriented[inward, -2:] = oriented[inward][:, [-1, -2]]
    return oriented


class BoundarySlider:
    """Tangential sliding of the boundary nodes of a volume mesh (module docstring).

    Parameters
    ----------
    points0 : (N, d) the input mesh; the boundary nodes are projected back onto it.
    cells : (M, d+1) volume cells: triangles in 2D or tetrahedra in 3D.
    feature_angle : degrees; facet normals turning by more than this across a ridge
        make it a feature (corner in 2D, feature edge in 3D).
    groups : (F,) optional integer tag per boundary facet, in the order of
        :func:`geometry.boundary_facets` ``(cells)`` (= ``self.facets``); nodes where
        the tag changes are fixed and patches never mix tags.

    Attributes
    ----------
    facets : (F, d) outward-oriented boundary facets.
    patch : (F,) patch index of each boundary facet, 0 .. n_patches-1.
    boundary_nodes, sliding_nodes, fixed_nodes : sorted node index arrays;
        ``fixed_nodes`` are the feature nodes (boundary nodes only).
    node_patch : (N,) patch of each sliding node, -1 elsewhere.
    """

    def __init__(self, points0: np.ndarray, cells: np.ndarray, feature_angle: float = 30.0,
                 groups: np.ndarray | None = None):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        points0 = np.asarray(points0, dtype=float)
        cells = np.asarray(cells)
        n, d = points0.shape
        if cells.shape[1] != d + 1:
            raise ValueError(f"boundary sliding needs volume cells with {d + 1} vertices,"
                             f" got {cells.shape[1]}")
        self.points0 = points0
        self.facets = oriented_boundary_facets(points0, cells)
        n_facets = len(self.facets)
        if groups is not None:
            groups = np.asarray(groups).reshape(-1)
            if len(groups) != n_facets:
                raise ValueError(f"groups has {len(groups)} tags for {n_facets} boundary"
                                 " facets")
        self.boundary_nodes = np.unique(self.facets)

        # Ridges: row r*d + i of facets(self.facets) belongs to boundary facet r.
        ridge_rows = facets(self.facets)
        _, ridge_of_row, ridge_counts = np.unique(ridge_rows, axis=0, return_inverse=True,
                                                  return_counts=True)
        ridge_of_row = ridge_of_row.reshape(-1)
        order = np.argsort(ridge_of_row, kind="stable")
        offsets = np.concatenate([[0], np.cumsum(ridge_counts)[:-1]])
        two = np.flatnonzero(ridge_counts == 2)
        fa = order[offsets[two]] // d
        fb = order[offsets[two] + 1] // d
        normals = cell_normals(points0, self.facets)
        cos_turn = np.einsum("fd,fd->f", normals[fa], normals[fb])
        smooth = cos_turn >= math.cos(math.radians(feature_angle))
        if groups is not None:
            smooth &= groups[fa] == groups[fb]
        feature = np.ones(len(ridge_counts), dtype=bool)
        feature[two[smooth]] = False

        graph = coo_matrix((np.ones(int(smooth.sum())), (fa[smooth], fb[smooth])),
                           shape=(n_facets, n_facets))
        self.n_patches, self.patch = connected_components(graph, directed=False)

        # Feature nodes: on a feature ridge, or touching facets of two or more patches.
        fixed = np.zeros(n, dtype=bool)
        fixed[ridge_rows[feature[ridge_of_row]].ravel()] = True
        node_rows = self.facets.ravel()
        patch_rows = np.repeat(self.patch, d)
        lo = np.full(n, self.n_patches)
        hi = np.full(n, -1)
        np.minimum.at(lo, node_rows, patch_rows)
        np.maximum.at(hi, node_rows, patch_rows)
        on_boundary = np.zeros(n, dtype=bool)
        on_boundary[self.boundary_nodes] = True
        fixed |= on_boundary & (lo != hi)
        self.fixed_mask = fixed
        self.sliding_mask = on_boundary & ~fixed
        self.fixed_nodes = np.flatnonzero(fixed)
        self.sliding_nodes = np.flatnonzero(self.sliding_mask)
        self.node_patch = np.where(self.sliding_mask, lo, -1)
        self._projectors: dict[int, SurfaceProjector] = {}
        self._flat_planes(normals)

    def _flat_planes(self, normals: np.ndarray) -> None:
        """Find the flat patches; per sliding node of one, its plane's point and unit
        normal (``plane_point``, ``plane_normal``, (N, d), NaN elsewhere)."""
        n, d = self.points0.shape
        counts = np.bincount(self.patch, minlength=self.n_patches)
        summed = np.stack([np.bincount(self.patch, weights=normals[:, c],
                                       minlength=self.n_patches) for c in range(d)], axis=1)
        unit = summed / np.maximum(np.linalg.norm(summed, axis=1), 1e-300)[:, None]
        corners = self.points0[self.facets]  # (F, d, d)
        origin = corners[:, 0]  # a point of each facet
        anchor = np.full((self.n_patches, d), np.nan)
        anchor[self.patch[::-1]] = origin[::-1]  # the first facet's point of each patch
        extent = np.linalg.norm(corners.max(axis=(0, 1)) - corners.min(axis=(0, 1)))
        height = np.abs(np.einsum("fkd,fd->fk", corners - anchor[self.patch][:, None],
                                  unit[self.patch])).max(axis=1)
        turn = np.linalg.norm(normals - unit[self.patch], axis=1)
        bad = np.zeros(self.n_patches, dtype=bool)
        np.logical_or.at(bad, self.patch, (height > 1e-12 * extent) | (turn > 1e-12))
        self.flat_patch = ~bad & (counts > 0)
        flat_nodes = self.sliding_mask.copy()
        flat_nodes[self.sliding_mask] = self.flat_patch[self.node_patch[self.sliding_mask]]
        self.flat_nodes = np.flatnonzero(flat_nodes)
        self.plane_point = np.full((n, d), np.nan)
        self.plane_normal = np.full((n, d), np.nan)
        patch_of = self.node_patch[self.flat_nodes]
        self.plane_point[self.flat_nodes] = anchor[patch_of]
        self.plane_normal[self.flat_nodes] = unit[patch_of]

    def normals(self, points: np.ndarray) -> np.ndarray:
        """Unit outward nodal normals (N, d) of the boundary at ``points``; 0 off it."""
        return node_normals(points, self.facets)

    def tangential(self, direction: np.ndarray, points: np.ndarray) -> np.ndarray:
        """The admissible part P v (N, d) of a nodal field ``direction`` (N, d).

        Sliding nodes: ``v_i - (v_i . n_i) n_i`` with the boundary normal at ``points``;
        fixed (feature) nodes: 0; other nodes: unchanged. P is an orthogonal projector
        per node (symmetric, idempotent), so ``b . P v = P b . v``.
        """
        out = np.array(direction, dtype=float, copy=True)
        s = self.sliding_nodes
        n_s = self.normals(points)[s]
        out[s] -= np.einsum("nd,nd->n", out[s], n_s)[:, None] * n_s
        out[self.fixed_nodes] = 0.0
        return out

    def projection_matrix(self, points: np.ndarray):
        """P as a sparse block-diagonal (N d, N d) CSR matrix, node-major dofs (i d + c).

        Identity on interior nodes, ``I - n_i n_i^T`` on sliding nodes, 0 on fixed ones.
        """
        import scipy.sparse as sp

        n, d = points.shape
        blocks = np.broadcast_to(np.eye(d), (n, d, d)).copy()
        s = self.sliding_nodes
        n_s = self.normals(points)[s]
        blocks[s] -= np.einsum("ni,nj->nij", n_s, n_s)
        blocks[self.fixed_nodes] = 0.0
        rows = np.repeat(np.arange(n * d).reshape(n, d), d, axis=1).ravel()
        cols = np.tile(np.arange(n * d).reshape(n, d), (1, d)).ravel()
        return sp.csr_matrix((blocks.ravel(), (rows, cols)), shape=(n * d, n * d))

    #: ``smooth`` or ``polygon`` (``SLIDER_PROJECTIONS``); set before the first
    #: projection (:meth:`TrackingProblem.volume` passes its ``projection``).
    projection = "smooth"

    def projector(self, patch: int) -> SmoothCurve | SmoothSurface | SurfaceProjector:
        """Closest-point projector onto one patch (built lazily): the smooth
        reconstruction through the input nodes of the patch's own facets (tangents and
        normals never mix across a feature), or the input facets themselves."""
        if self.projection not in SLIDER_PROJECTIONS:
            raise ValueError(f"projection must be one of {SLIDER_PROJECTIONS},"
                             f" not {self.projection!r}")
        if patch not in self._projectors:
            facets_of = self.facets[self.patch == patch]
            if self.projection == "smooth":
                self._projectors[patch] = reconstruction(self.points0, facets_of)
            else:
                self._projectors[patch] = SurfaceProjector(self.points0, facets_of)
        return self._projectors[patch]

    def project(self, points: np.ndarray) -> np.ndarray:
        """A copy of ``points`` (N, d) with sliding nodes on the input boundary.

        Each sliding node goes to its closest point on its own patch (:meth:`projector`:
        the smooth reconstruction or the input facets; onto its plane for a flat patch,
        module docstring); fixed nodes are reset to the input; interior nodes are
        unchanged.
        """
        out = np.array(points, dtype=float, copy=True)
        f = self.flat_nodes
        normal = self.plane_normal[f]
        out[f] -= np.einsum("nd,nd->n", out[f] - self.plane_point[f], normal)[:, None] * normal
        s = self.sliding_nodes
        patches = self.node_patch[s]
        for patch in np.flatnonzero(~self.flat_patch):
            nodes = s[patches == patch]
            if len(nodes):
                out[nodes] = self.projector(int(patch)).project(out[nodes])[0]
        out[self.fixed_nodes] = self.points0[self.fixed_nodes]
        return out

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (S,) of each sliding node from its patch (:meth:`projector`; from its
        plane for a flat patch: the same for nodes over the patch)."""
        s = self.sliding_nodes
        out = np.zeros(len(s))
        patches = self.node_patch[s]
        flat = self.flat_patch[patches]
        f = s[flat]
        out[flat] = np.abs(np.einsum("nd,nd->n", points[f] - self.plane_point[f],
                                     self.plane_normal[f]))
        for patch in np.flatnonzero(~self.flat_patch):
            pick = patches == patch
            if pick.any():
                out[pick] = self.projector(int(patch)).project(points[s[pick]])[1]
        return out
