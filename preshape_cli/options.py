"""Options of the descent: a plain dataclass, importable without numpy (fast CLI start)."""

from __future__ import annotations

from dataclasses import dataclass

STEP_RULES = ("adaptive", "paper")
METHODS = ("lbfgs", "gradient")
#: ftol compares J with its value this many iterations back (per-iteration average).
FTOL_WINDOW = 5


@dataclass(frozen=True)
class Options:
    """Parameters of the descent, preshape's defaults.

    The paper's plain descent is ``method="gradient", step_rule="paper"`` (each line
    search starts at ``step`` = c = 0.01).
    """

    alpha_le: float = 0.02
    alpha_l2: float = 1.0
    mu: float = 1.0
    step: float = 0.01
    step_rule: str = "adaptive"
    step_growth: float = 2.0
    gtol: float = 1e-3
    ftol: float = 2e-3
    max_iter: int = 100
    armijo: float = 1e-4
    max_trials: int = 40
    volume_floor: float = 1e-3
    solver: str = "auto"
    metric_update: int = 0
    shape_weight: float = 0.0
    holdall_shape_weight: float = 1e-3
    method: str = "lbfgs"
    memory: int = 10

    def __post_init__(self) -> None:
        if self.step_rule not in STEP_RULES:
            raise ValueError(f"step_rule must be one of {STEP_RULES}, not {self.step_rule!r}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, not {self.method!r}")
