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


def solve_direct(matrix: sp.csr_matrix, rhs: np.ndarray, guess: np.ndarray | None) -> np.ndarray:
    """Solve by sparse LU (SuperLU, COLAMD ordering)."""
    import scipy.sparse.linalg as spla

    return spla.splu(matrix.tocsc()).solve(rhs)


def solve_cg(matrix: sp.csr_matrix, rhs: np.ndarray, guess: np.ndarray | None) -> np.ndarray:
    """Jacobi-preconditioned CG to relative residual ``CG_RTOL``, warm-started."""
    import scipy.sparse.linalg as spla

    inverse_diagonal = 1.0 / matrix.diagonal()
    preconditioner = spla.LinearOperator(matrix.shape, matvec=lambda r: inverse_diagonal * r)
    solution, info = spla.cg(matrix, rhs, x0=guess, rtol=CG_RTOL, atol=0.0,
                             maxiter=10 * matrix.shape[0], M=preconditioner)
    if info != 0:
        raise ConvergenceError(
            f"conjugate gradients did not converge in {info} iterations, try --solver direct"
        )
    return solution


SOLVERS = {"direct": solve_direct, "cg": solve_cg}
SOLVER_CHOICES = ("auto", *SOLVERS)


def choose_solver(name: str, n_unknowns: int, dim: int):
    """The solve function for ``name``; ``auto`` means direct in 2D up to 2e5 unknowns."""
    if name == "auto":
        name = "direct" if dim == 2 and n_unknowns <= 200_000 else "cg"
    return SOLVERS[name]
