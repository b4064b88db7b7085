"""The pre-shape parameterization tracking objective J and its exact derivative DJ.

Discrete form (paper ``Eq_FinalGeneralParamTrackingProblem``) on P1
simplices with a quadrature rule whose points move with the cell:

    J(X) = 1/2 sum_C sum_p w_p |C|(X) (g(p) rho_C - f(x_p))^2,
    rho_C = |C|(X0) / |C|(X),   f = s q,   s = int g / int q.

Its derivative (``Theorem_ShapeDeriv`` with ``Eq_MaterialDerivativefExtForce``
before its last simplification) is exact for the discrete J, because for P1 cells
``d|C|/dt = |C| div_Gamma V`` and ``d rho/dt = -rho div_Gamma V`` hold exactly:

    DJ[V] = - sum_C sum_p w_p |C| [ 1/2((g rho)^2 - f^2) div_Gamma V
                                    + (g rho - f) D_m f[V](x_p) ],
    D_m f[V] = s grad q . V - (s / Q) q dQ[V],
    dQ[V] = sum_C sum_p w_p |C| (grad q . V + q div_Gamma V).

The objective is a sum of terms (:class:`~preshape_cli.terms.objective.Objective`), each
with ``value`` and ``value_and_gradient``, so that further terms can be added without
touching the optimizer. Gradients are nodal arrays (N, d): ``DJ[V] = sum_i grad_i . V_i``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from preshape_cli.geometry.refinement import (
    QUADRATURE_TOLERANCE,
    REFINE_MARGIN,
    cell_integrals,
    subdivision_levels,
)
from preshape_cli.geometry.simplices import (
    CHUNK,
    IterateCache,
    barycentric_gradients,
    cell_volumes,
    quadrature_rule,
    row_blocks,
    scatter_to_nodes,
)
from preshape_cli.geometry.subdivision import composite_rule
from preshape_cli.targets.target import Target


@dataclass(frozen=True)
class QuadratureBlock:
    """A block of cells that share one rule: ``rows`` (a slice or indices into the term's
    cells), the rule's barycentric points ``bary`` (P, k+1) and weights ``weights`` (P,)
    summing to 1, g at its points ``g_quad`` (m, P), and the ``key`` a target that
    locates points remembers them by."""

    rows: slice | np.ndarray
    bary: np.ndarray
    weights: np.ndarray
    g_quad: np.ndarray
    key: tuple


@dataclass
class DensityState:
    """Per-cell quantities of the density term at one iterate; the quadrature
    quantities per block of :attr:`DensityTracking.blocks` (quadrature axis p)."""

    volumes: np.ndarray  # (M,) |C|(X)
    rho: np.ndarray  # (M,) |C|(X0)/|C|(X)
    q_quad: list[np.ndarray]  # per block (m, P): q / Q at the quadrature points
    scale: float  # int g, so that f = scale * q_quad
    q_integral: float  # Q = int q
    blocks: list[QuadratureBlock] = field(repr=False, default_factory=list)

    def residual(self, i: int) -> np.ndarray:
        """g rho - f at the quadrature points of block ``i``, (m, P)
        (:func:`density_residual`)."""
        block = self.blocks[i]
        return density_residual(block.g_quad * self.rho[block.rows, None],
                                self.scale * self.q_quad[i])

    def cell_means(self) -> tuple[np.ndarray, np.ndarray]:
        """The cell means (M,) of g (on X0) and of f = s q / Q (on X) with each cell's
        rule."""
        m = len(self.volumes)
        g_mean, f_mean = np.empty(m), np.empty(m)
        for block, q in zip(self.blocks, self.q_quad):
            g_mean[block.rows] = block.g_quad @ block.weights
            f_mean[block.rows] = self.scale * (q @ block.weights)
        return g_mean, f_mean


#: Residuals g rho - f within this fraction of g rho + f are rounding and count as 0: a
#: target equal to the input's own density (``--target g``, whose residuals are rounding
#: errors far below this fraction) then gives J = 0 and DJ = 0 exactly,
#: so the descent stops at once (stationary) instead of chasing rounding errors.
RESIDUAL_FLOOR = 1e-12


def density_residual(g_rho: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``g rho - f`` (same shape as the inputs), 0 where it is within
    ``RESIDUAL_FLOOR * (g rho + f)`` (rounding)."""
    residual = g_rho - f
    np.copyto(residual, 0.0, where=np.abs(residual) <= RESIDUAL_FLOOR * (g_rho + f))
    return residual


def refinable(target) -> bool:
    """Whether the density term refines its cell rules for ``target``: an expression in
    x, y, z (or a cell size given by one). A field, relative or Python target keeps the
    plain rule: a P1 field is linear in the input's cells, and locating the extra points
    of refined rules in its mesh would cost each iteration a search."""
    from preshape_cli.targets.target import ExpressionTarget, SizeTarget

    if isinstance(target, SizeTarget):
        target = target.size
    return isinstance(target, ExpressionTarget)


@dataclass
class DensityTracking:
    """The parameterization tracking term on the cells ``cells`` (M, k+1).

    ``g`` (N,) is the initial node density carried with the nodes, ``points0`` the
    model manifold X0 (the input mesh), ``target`` the un-normalised q.

    Each cell C has its own rule: the degree-2 rule on the ``n_C^k`` sub-simplices of a
    uniform refinement of its reference simplex (``levels``, n_C = 1 the plain rule;
    :mod:`preshape_cli.geometry.refinement`), chosen where q varies within the cell so that
    its integral of q is right to ``quadrature_tolerance`` (0: the plain rule
    everywhere; 0 too for targets that are not expressions, :func:`refinable`). The
    points are fixed barycentric combinations of the cell's vertices, so J keeps the
    form of the module docstring and DJ stays exact; the rule changes only through
    :meth:`refine` (between iterations), never within a line search.
    """

    points0: np.ndarray
    cells: np.ndarray
    g: np.ndarray
    target: Target
    quadrature_tolerance: float = QUADRATURE_TOLERANCE
    bary: np.ndarray = field(init=False)
    weights: np.ndarray = field(init=False)
    volumes0: np.ndarray = field(init=False)
    g_quad: np.ndarray = field(init=False)
    g_integral: float = field(init=False)
    levels: np.ndarray = field(init=False)
    blocks: list[QuadratureBlock] = field(init=False, repr=False)
    cache: IterateCache = field(init=False, repr=False)
    #: Keep :meth:`quadrature_gradients` of a frozen iterate, which a Gauss-Newton step
    #: asks for twice (DJ, then its matrix); set by the Gauss-Newton method only, since
    #: they take (k+1+P) d floats a cell.
    keep_quadrature_gradients: bool = field(default=False, init=False)
    #: Whether gtol's reference ||U_0|| includes this term (the Term protocol).
    counts_for_gtol = True
    role = "density"
    on_root = False

    def __post_init__(self) -> None:
        self.bary, self.weights = quadrature_rule(self.cells.shape[1] - 1)
        self.volumes0 = cell_volumes(self.points0, self.cells)
        self.g_quad = self.g[self.cells] @ self.bary.T
        self.g_integral = self.total(float(np.sum(self.volumes0 * (self.g_quad @ self.weights))))
        #: The nodes of the cells (the screening of :meth:`refine` evaluates q there).
        self.nodes = np.unique(self.cells)
        self.set_levels(np.ones(len(self.cells), dtype=np.int64))
        if not refinable(self.target):
            self.quadrature_tolerance = 0.0
        if self.quadrature_tolerance > 0:
            self.refine(self.points0)

    def set_levels(self, levels: np.ndarray) -> None:
        """Use the subdivision ``levels`` (M,) (powers of 2) from now on: the blocks of
        cells with one rule, and fresh iterate caches."""
        self.levels = levels
        self.cache = IterateCache()
        self.gradients_cache = IterateCache()
        k = self.cells.shape[1] - 1
        if np.all(levels == 1):  # the plain rule: today's blocks of consecutive cells
            self.blocks = [QuadratureBlock(b, self.bary, self.weights, self.g_quad[b],
                                           ("quadrature", b.start))
                           for b in row_blocks(len(self.cells))]
            return
        self.blocks = []
        for n in np.unique(levels):
            rows = np.flatnonzero(levels == n)
            bary, weights = composite_rule(k, int(n))
            per_block = max(1, CHUNK * len(self.weights) // len(weights))
            for start in range(0, len(rows), per_block):
                part = rows[start:start + per_block]
                self.blocks.append(QuadratureBlock(part, bary, weights,
                                                   self.g[self.cells[part]] @ bary.T,
                                                   ("quadrature", int(n), start)))

    def refine(self, points: np.ndarray) -> bool:
        """Refine the rule of the cells whose integral of q at ``points`` needs it
        (:func:`~preshape_cli.geometry.refinement.subdivision_levels`): when a cell needs a
        finer rule than its own for ``quadrature_tolerance``, every cell gets the rule
        of ``REFINE_MARGIN`` times that tolerance (a cell's level never decreases, so
        that J changes as little and as seldom as possible); whether the rule changed
        (on any rank)."""
        if self.quadrature_tolerance <= 0:
            return False
        tolerance = self.quadrature_tolerance
        known = dict(plain=self.plain_rule_figures(points), nodes=self.nodes)
        levels, _ = subdivision_levels(points, self.cells, self.target, tolerance, **known)
        if self.total(float(np.count_nonzero(levels > self.levels))) == 0:
            return False
        # Refine for a tighter tolerance than the one that asked for it, so that the
        # next few iterates (nodes moving into the target's features) need no change.
        levels, _ = subdivision_levels(points, self.cells, self.target,
                                       tolerance * REFINE_MARGIN, **known)
        self.set_levels(np.maximum(levels, self.levels))
        return True

    def plain_rule_figures(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The means of q over the plain rule's points and their max/min (M,) each at
        ``points``: from :meth:`state`'s values (J's pass at that iterate, usually cached)
        in the cells that have the plain rule, evaluated in the others."""
        st = self.state(points)
        means, spread = np.empty(len(self.cells)), np.empty(len(self.cells))
        refined = self.levels > 1
        for block, q in zip(self.blocks, st.q_quad):
            if isinstance(block.rows, slice) or not refined[block.rows[0]]:
                q = q * st.q_integral
                means[block.rows] = q @ block.weights
                with np.errstate(divide="ignore", invalid="ignore"):
                    spread[block.rows] = q.max(axis=1) / q.min(axis=1)
        if refined.any():
            rows = np.flatnonzero(refined)
            means[rows], spread[rows] = cell_integrals(points, self.cells[rows], self.target,
                                                       1, spread=True)
        return means, spread

    def total(self, value: float) -> float:
        """The sum over all cells of a sum over this term's cells: ``value`` itself here;
        the PETSc backend (:mod:`preshape_cli.parallel`), whose ranks each hold a part of
        the cells, sums it over the ranks."""
        return value

    def total_nodes(self, values: np.ndarray) -> np.ndarray:
        """:meth:`total` of a nodal array (N,) of sums over this term's cells."""
        return values

    def state(self, points: np.ndarray) -> DensityState:
        """Per-cell quantities at ``points``; the last one is kept for a frozen iterate,
        since the optimizer asks for J, DJ and the log's density errors at the same
        iterate (:class:`~preshape_cli.geometry.simplices.IterateCache`). Computed on blocks of
        cells (:attr:`blocks`), as are J and DJ below; each block's quadrature
        points are given to the target with the block's ``key``, so that a target that
        locates points in a mesh starts from the previous iterate's cells."""
        cached = self.cache.get(points)
        if cached is not None:
            return cached
        m, d = len(self.cells), points.shape[1]
        volumes, q_mean, q_quad = np.empty(m), np.empty(m), []
        for block in self.blocks:
            cells = self.cells[block.rows]
            volumes[block.rows] = cell_volumes(points, cells)
            x_quad = block.bary @ np.take(points, cells, axis=0)  # (m, P, d)
            q = self.target.value(x_quad.reshape(-1, d), key=block.key
                                  ).reshape(len(cells), -1)
            q_quad.append(q)
            q_mean[block.rows] = q @ block.weights
        q_integral = self.total(float(volumes @ q_mean))
        # Work with q / Q (so that f = G q/Q), which keeps every product of order one
        # whatever the scale of the user's q (1e-200 and 1e200 alike).
        q_quad = [q / q_integral for q in q_quad]
        state = DensityState(volumes=volumes, rho=self.volumes0 / volumes, q_quad=q_quad,
                             scale=self.g_integral, q_integral=q_integral,
                             blocks=self.blocks)
        return self.cache.put(points, state)

    def quadrature_gradients(self, points: np.ndarray, i: int, q_integral: float
                             ) -> tuple[np.ndarray, np.ndarray]:
        """The gradient of q/Q at the quadrature points of the cells of block ``i``
        (m, P, d), with Q = ``q_integral``, and their barycentric gradients (m, k+1, d),
        at ``points``."""
        kept = self.gradients_cache.get(points)
        if kept is not None and i in kept:
            return kept[i]
        block = self.blocks[i]
        cells = self.cells[block.rows]
        d = points.shape[1]
        x_quad = block.bary @ np.take(points, cells, axis=0)  # (m, P, d)
        _, dq = self.target.value_and_gradient(x_quad.reshape(-1, d), key=block.key)
        parts = (dq.reshape(len(cells), -1, d) / q_integral, barycentric_gradients(points, cells))
        if self.keep_quadrature_gradients:
            if kept is None:
                kept = self.gradients_cache.put(points, {})
            kept[i] = parts
        return parts

    def _sums(self, st: DensityState) -> tuple[float, float]:
        """J and r_q = sum_C sum_p w_p |C| (g rho - f) q/Q, by blocks of cells."""
        value = r_q = 0.0
        for i, block in enumerate(self.blocks):
            residual = st.residual(i)
            volumes, w = st.volumes[block.rows], block.weights
            value += 0.5 * float(volumes @ ((residual * residual) @ w))
            r_q += float(volumes @ ((residual * st.q_quad[i]) @ w))
        return self.total(value), self.total(r_q)

    def value(self, points: np.ndarray) -> float:
        """J(X) for points (N, d)."""
        return self._sums(self.state(points))[0]

    def value_and_gradient(self, points: np.ndarray) -> tuple[float, np.ndarray]:
        """J(X) and the nodal derivative (N, d) with DJ[V] = sum_i grad_i . V_i."""
        st = self.state(points)
        m, k1 = self.cells.shape
        d = points.shape[1]
        s = st.scale  # with q/Q in place of q: s = int g and Q = 1 below
        value, r_q = self._sums(st)
        local = np.empty((m, k1, d))
        for i, block in enumerate(self.blocks):
            volumes, q, w = st.volumes[block.rows], st.q_quad[i], block.weights
            g_rho = block.g_quad * st.rho[block.rows, None]  # (m, P)
            f = s * q
            residual = density_residual(g_rho, f)
            dq, grad_lambda = self.quadrature_gradients(points, i, st.q_integral)
            # Quadrature sums sum_p w_p |C| h_p are |C| (h @ w).
            # div_Gamma V terms, per cell: -|C| sum_p w_p 1/2 ((g rho)^2 - f^2), and the
            # normalisation's derivative through dQ[V] = sum w|C| (grad q . V(x_p)
            # + q div V), with r_q = sum w|C| (g rho - f) q.
            div_coeff = volumes * (s * r_q * (q @ w) - 0.5 * ((residual * (g_rho + f)) @ w))
            # grad q . V(x_p) terms: V(x_p) = sum_a lambda_a(p) V_a.
            point_coeff = (s * (r_q - residual)) * (volumes[:, None] * w)  # (m, P)
            part = div_coeff[:, None, None] * grad_lambda
            part += block.bary.T @ (point_coeff[:, :, None] * dq)  # sum_p c_p lambda_a(p) dq_p
            local[block.rows] = part
        return value, scatter_to_nodes(self.cells, local, len(points))

    def target_scale(self, points: np.ndarray) -> float:
        """J's natural scale at ``points``: ``1/2 int f^2``, the J of a mesh with no
        nodes' density at all (g rho = 0); J / target_scale is the squared relative L2
        error of the density."""
        st = self.state(points)
        total = 0.0
        for i, block in enumerate(self.blocks):
            f = st.scale * st.q_quad[i]
            total += float(st.volumes[block.rows] @ ((f * f) @ block.weights))
        return 0.5 * self.total(total)

    def cell_density_ratio(self, points: np.ndarray) -> np.ndarray:
        """Achieved over target density per cell, (M,): mean(g) rho / mean(f) (each
        cell's rule); 1 is perfect."""
        st = self.state(points)
        g_mean, f_mean = st.cell_means()
        return g_mean * st.rho / f_mean

    def node_fields(self, points: np.ndarray) -> dict[str, np.ndarray]:
        """Nodal fields (N,): ``target`` f at the nodes and achieved ``density``.

        ``density`` is the mean over each node's cells of mean(g) rho, the same
        averaging that defines g from the input mesh.
        """
        st = self.state(points)
        n = len(points)
        k1 = self.cells.shape[1]
        counts = self.total_nodes(np.bincount(self.cells.ravel(), minlength=n))
        used = counts > 0
        target = np.zeros(n)
        target[used] = st.scale * self.target.value(points[used]) / st.q_integral
        cell_density = (self.g_quad @ self.weights) * st.rho
        sums = self.total_nodes(np.bincount(self.cells.ravel(),
                                            weights=np.repeat(cell_density, k1), minlength=n))
        density = np.divide(sums, counts, out=np.zeros(n), where=counts > 0)
        return {"target": target, "density": density}
