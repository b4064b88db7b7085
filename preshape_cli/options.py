"""Options of the descent: a plain dataclass, importable without numpy (fast CLI start)."""

from __future__ import annotations

from dataclasses import dataclass

STEP_RULES = ("adaptive", "paper")
METHODS = ("lbfgs", "gradient")
#: ftol compares J with its value this many iterations back (per-iteration average).
FTOL_WINDOW = 5
#: Threshold of the angle term when ``min_angle`` is None, by cell dimension k: corner
#: angles of triangles (2D meshes and surfaces), dihedral angles of tetrahedra.
DEFAULT_MIN_ANGLE = {2: 30.0, 3: 15.0}


@dataclass(frozen=True)
class Options:
    """Parameters of the descent, preshape's defaults.

    The paper's plain descent is ``method="gradient", step_rule="paper"`` (each line
    search starts at ``step`` = c = 0.01).

    ``shape_weight`` is the weight beta of the angle term
    (:class:`~preshape_cli.shape.AngleShape`) added to the density term, and
    ``min_angle`` its threshold theta0 in degrees (None: ``DEFAULT_MIN_ANGLE`` by cell
    dimension); ``shape_weight=0`` is the paper's objective.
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
    min_angle: float | None = None
    holdall_shape_weight: float = 1e-3
    method: str = "lbfgs"
    memory: int = 10

    def __post_init__(self) -> None:
        if self.step_rule not in STEP_RULES:
            raise ValueError(f"step_rule must be one of {STEP_RULES}, not {self.step_rule!r}")
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, not {self.method!r}")
        if self.min_angle is not None and not 0.0 < self.min_angle < 90.0:
            raise ValueError(f"min_angle must be in (0, 90) degrees, not {self.min_angle!r}")

    def angle_threshold(self, k: int) -> float:
        """theta0 in degrees of the angle term on k-simplices (k = 2 or 3)."""
        return DEFAULT_MIN_ANGLE[k] if self.min_angle is None else self.min_angle
