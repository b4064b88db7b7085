"""Armijo backtracking under an inversion-safe check.

Step ``X - t U`` with ``t = t0 * 0.5^j`` for the first j that gives an admissible mesh
(no inverted or degenerate cell) and sufficient decrease
``J(X - tU) <= J(X) - sigma t DJ[U]``. Only ``objective`` is evaluated here, no metric
assembly (the descent's computes DJ with J, and keeps it for the accepted trial).

With ``repair``, a trial that is not admissible may instead change the direction
(e.g. hold the nodes of the cells that fell below the quality floor) and be tried again
at the same t: ``repair(candidate, direction)`` returns the new direction and its slope
DJ[direction], or None to halve t as usual.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from preshape_cli.geometry.simplices import frozen

#: A line search with no earlier step to start from (the first, or L-BFGS without
#: pairs) starts where no node moves by more than this fraction of its local cell
#: size (:func:`~preshape_cli.geometry.simplices.node_sizes`): a step of the order of
#: the cells', where the scale of U alone says nothing (the metric's scale is arbitrary).
FIRST_MOVE = 0.25


def capped_step(initial: float, direction: np.ndarray, sizes: np.ndarray) -> float:
    """``initial``, or less where a node of ``direction`` (N, d) would move by more than
    ``FIRST_MOVE`` of its size ``sizes`` (N,) at that step."""
    speed = float(np.max(np.linalg.norm(direction, axis=1) / sizes, initial=0.0))
    return min(initial, FIRST_MOVE / speed) if speed > 0.0 else initial


@dataclass(frozen=True)
class StepResult:
    """Outcome of one line search: accepted step t (0 if none), J there, trials used."""

    accepted: bool
    step: float
    points: np.ndarray
    value: float
    trials: int


def backtracking(
    points: np.ndarray,
    direction: np.ndarray,
    value: float,
    slope: float,
    initial_step: float,
    objective: Callable[[np.ndarray], float],
    admissible: Callable[[np.ndarray], bool],
    retract: Callable[[np.ndarray], np.ndarray] | None = None,
    sigma: float = 1e-4,
    shrink: float = 0.5,
    max_trials: int = 40,
    repair: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, float] | None] | None = None,
) -> StepResult:
    """Search ``t = initial_step * shrink^j`` along ``points - t direction``.

    ``slope`` is DJ[direction] (> 0 for a descent direction). ``retract`` maps each
    trial back onto the shape (surfaces) before it is checked. Returns the first
    admissible trial with sufficient decrease, or ``accepted=False`` after
    ``max_trials`` halvings of t. Repairs have their own budget of ``max_trials``, so
    that a long step that pushes new cells below the floor at every repair (a
    Gauss-Newton step with the target met and J still falling) does not use up the
    trials at t = 1 and fail the search.
    """
    step, halvings, repairs, trial = initial_step, 0, 0, 0
    while halvings < max_trials:
        trial += 1
        candidate = points - step * direction
        if retract is not None:
            candidate = retract(candidate)
        frozen(candidate)
        if admissible(candidate):
            new_value = objective(candidate)
            if np.isfinite(new_value) and new_value <= value - sigma * step * slope:
                return StepResult(True, step, candidate, new_value, trial)
        elif repair is not None and repairs < max_trials:
            repaired = repair(candidate, direction)
            if repaired is not None:
                direction, slope = repaired
                repairs += 1
                continue
        step *= shrink
        halvings += 1
    return StepResult(False, 0.0, points, value, trial)
