"""The pre-shape parameterization tracking objective J and its exact derivative DJ.

Discrete form (DESIGN §2, paper ``Eq_FinalGeneralParamTrackingProblem``) on P1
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

The objective is a sum of terms (:class:`Objective`), each with ``value`` and
``value_and_gradient``, so that further terms can be added without touching the
optimizer. Gradients are nodal arrays (N, d): ``DJ[V] = sum_i grad_i . V_i``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .density import Target
from .geometry import barycentric_gradients, cell_volumes, quadrature_rule, scatter_to_nodes


@dataclass
class DensityState:
    """Per-cell quantities of the density term at one iterate (quadrature axis p)."""

    volumes: np.ndarray  # (M,) |C|(X)
    rho: np.ndarray  # (M,) |C|(X0)/|C|(X)
    g_quad: np.ndarray  # (M, P) g at quadrature points
    x_quad: np.ndarray  # (M, P, d)
    q_quad: np.ndarray  # (M, P) q / Q at the quadrature points
    scale: float  # int g, so that f = scale * q_quad
    q_integral: float  # Q = int q

    @property
    def f_quad(self) -> np.ndarray:
        return self.scale * self.q_quad

    @property
    def residual(self) -> np.ndarray:
        """g rho - f at the quadrature points, (M, P)."""
        return self.g_quad * self.rho[:, None] - self.f_quad


@dataclass
class DensityTracking:
    """The parameterization tracking term on the cells ``cells`` (M, k+1).

    ``g`` (N,) is the initial node density carried with the nodes, ``points0`` the
    model manifold X0 (the input mesh), ``target`` the un-normalised q.
    """

    points0: np.ndarray
    cells: np.ndarray
    g: np.ndarray
    target: Target
    bary: np.ndarray = field(init=False)
    weights: np.ndarray = field(init=False)
    volumes0: np.ndarray = field(init=False)
    g_quad: np.ndarray = field(init=False)
    g_integral: float = field(init=False)

    def __post_init__(self) -> None:
        self.bary, self.weights = quadrature_rule(self.cells.shape[1] - 1)
        self.volumes0 = cell_volumes(self.points0, self.cells)
        self.g_quad = self.g[self.cells] @ self.bary.T
        self.g_integral = float(np.sum(self.volumes0 * (self.g_quad @ self.weights)))

    def state(self, points: np.ndarray) -> DensityState:
        """Per-cell quantities at ``points``; the last one is kept, since the optimizer
        asks for J, DJ and the log's density errors at the same iterate (iterates are
        new arrays, never modified in place)."""
        cached = getattr(self, "_last", None)
        if cached is not None and cached[0] is points:
            return cached[1]
        volumes = cell_volumes(points, self.cells)
        x_quad = self.bary @ np.take(points, self.cells, axis=0)  # (M, P, d)
        q_quad = self.target.value(x_quad.reshape(-1, points.shape[1])).reshape(x_quad.shape[:2])
        q_integral = float(np.sum(volumes * (q_quad @ self.weights)))
        # Work with q / Q (so that f = G q/Q), which keeps every product of order one
        # whatever the scale of the user's q (1e-200 and 1e200 alike).
        state = DensityState(
            volumes=volumes,
            rho=self.volumes0 / volumes,
            g_quad=self.g_quad,
            x_quad=x_quad,
            q_quad=q_quad / q_integral,
            scale=self.g_integral,
            q_integral=q_integral,
        )
        self._last = (points, state)
        return state

    def value(self, points: np.ndarray) -> float:
        """J(X) for points (N, d)."""
        st = self.state(points)
        residual = st.residual
        return 0.5 * float(st.volumes @ ((residual * residual) @ self.weights))

    def value_and_gradient(self, points: np.ndarray) -> tuple[float, np.ndarray]:
        """J(X) and the nodal derivative (N, d) with DJ[V] = sum_i grad_i . V_i."""
        st = self.state(points)
        d = points.shape[1]
        w = self.weights
        g_rho = st.g_quad * st.rho[:, None]  # (M, P)
        f = st.f_quad
        residual = g_rho - f
        # Quadrature sums sum_p w_p |C| h_p are |C| (h @ w): no (M, P) weight array.
        value = 0.5 * float(st.volumes @ ((residual * residual) @ w))

        _, dq = self.target.value_and_gradient(st.x_quad.reshape(-1, d))
        dq = dq.reshape(*st.x_quad.shape) / st.q_integral  # (M, P, d), gradient of q/Q
        grad_lambda = barycentric_gradients(points, self.cells)  # (M, k+1, d)
        s = st.scale  # with q/Q in place of q: s = int g and Q = 1 below

        # div_Gamma V terms, per cell: -|C| sum_p w_p 1/2 ((g rho)^2 - f^2) ...
        div_coeff = -0.5 * st.volumes * ((residual * (g_rho + f)) @ w)
        # ... and the normalisation's derivative through dQ[V] = sum w|C| (grad q . V(x_p)
        # + q div V), with r_q = sum w|C| (g rho - f) q.
        r_q = float(st.volumes @ ((residual * st.q_quad) @ w))
        div_coeff += s * r_q * st.volumes * (st.q_quad @ w)
        # grad q . V(x_p) terms: V(x_p) = sum_a lambda_a(p) V_a.
        point_coeff = (s * (r_q - residual)) * (st.volumes[:, None] * w)  # (M, P)
        local = div_coeff[:, None, None] * grad_lambda
        local += self.bary.T @ (point_coeff[:, :, None] * dq)  # sum_p c_p lambda_a(p) dq_p
        return value, scatter_to_nodes(self.cells, local, len(points))

    def cell_density_ratio(self, points: np.ndarray) -> np.ndarray:
        """Achieved over target density per cell, (M,): mean(g) rho / mean(f); 1 is perfect."""
        st = self.state(points)
        return (st.g_quad @ self.weights) * st.rho / (st.f_quad @ self.weights)

    def node_fields(self, points: np.ndarray) -> dict[str, np.ndarray]:
        """Nodal fields (N,): ``target`` f at the nodes and achieved ``density``.

        ``density`` is the mean over each node's cells of mean(g) rho, the same
        averaging that defines g from the input mesh.
        """
        st = self.state(points)
        n = len(points)
        k1 = self.cells.shape[1]
        used = np.bincount(self.cells.ravel(), minlength=n) > 0
        target = np.zeros(n)
        target[used] = st.scale * self.target.value(points[used]) / st.q_integral
        cell_density = (st.g_quad @ self.weights) * st.rho
        sums = np.bincount(self.cells.ravel(), weights=np.repeat(cell_density, k1), minlength=n)
        counts = np.bincount(self.cells.ravel(), minlength=n)
        density = np.divide(sums, counts, out=np.zeros(n), where=counts > 0)
        return {"target": target, "density": density}


@dataclass
class Objective:
    """A weighted sum of terms, each with ``value`` and ``value_and_gradient``."""

    terms: list[tuple[float, object]]

    def value(self, points: np.ndarray) -> float:
        return float(sum(w * term.value(points) for w, term in self.terms))

    def value_and_gradient(self, points: np.ndarray) -> tuple[float, np.ndarray]:
        total, gradient = 0.0, np.zeros_like(points)
        for w, term in self.terms:
            value, grad = term.value_and_gradient(points)
            total += w * value
            gradient += w * grad
        return total, gradient
