"""Linear solvers for the SPD metric system, in a registry that drives the CLI choices.

``direct`` factorises with SuperLU; ``cg`` is conjugate gradients with a Jacobi
preconditioner, warm-started from the previous solution (DESIGN §7: the L2 term keeps
the system well conditioned, so CG at a modest tolerance beats factorisation,
in 3D by far). ``auto`` picks by problem size and dimension.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .errors import ConvergenceError

if TYPE_CHECKING:
    import numpy as np
    import scipy.sparse as sp

CG_RTOL = 1e-6


def factor_direct(matrix: sp.csr_matrix):
    """Sparse LU factors of the SPD ``matrix``; returns ``solve(rhs, guess)``.

    Minimum degree on A^T + A with symmetric pivoting: on the sphere's hold-all metric
    (12057 unknowns) it factors in 1.1 s with 6.2e6 nonzeros, COLAMD in 2.3 s with 1.1e7.
    """
    import scipy.sparse.linalg as spla

    factors = spla.splu(matrix.tocsc(), permc_spec="MMD_AT_PLUS_A",
                        options={"SymmetricMode": True})
    return lambda rhs, guess=None: factors.solve(rhs)


def factor_cg(matrix: sp.csr_matrix):
    """Jacobi-preconditioned CG to relative residual ``CG_RTOL``, warm-started from
    ``guess``; returns ``solve(rhs, guess)``."""
    import scipy.sparse.linalg as spla

    inverse_diagonal = 1.0 / matrix.diagonal()
    preconditioner = spla.LinearOperator(matrix.shape, matvec=lambda r: inverse_diagonal * r)

    def solve(rhs: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
        solution, info = spla.cg(matrix, rhs, x0=guess, rtol=CG_RTOL, atol=0.0,
                                 maxiter=10 * matrix.shape[0], M=preconditioner)
        if info != 0:
            raise ConvergenceError(f"conjugate gradients did not converge in {info}"
                                   " iterations, try --solver direct")
        return solution

    return solve


SOLVERS = {"direct": factor_direct, "cg": factor_cg}
SOLVER_CHOICES = ("auto", *SOLVERS)


def choose_solver(name: str, n_unknowns: int, dim: int):
    """The factory ``matrix -> solve(rhs, guess)`` for ``name``.

    ``auto`` means direct up to 4e5 unknowns in 2D and 6e4 in 3D (fill-in grows
    faster in 3D), CG beyond.
    """
    if name == "auto":
        name = "direct" if n_unknowns <= (400_000 if dim == 2 else 60_000) else "cg"
    return SOLVERS[name]
