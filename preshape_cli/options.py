"""Options of the descent: a plain dataclass, importable without numpy (fast CLI start)."""

from __future__ import annotations

from dataclasses import dataclass

STEP_RULES = ("adaptive", "paper")
METHODS = ("lbfgs", "gradient")
#: ftol compares J with its value this many iterations back (per-iteration average).
FTOL_WINDOW = 5
#: Threshold (degrees) of the angle term when ``min_angle`` is None, by cell dimension k:
#: corner angles of triangles (2D meshes and surfaces). Tetrahedra (k = 3) have none, so
#: the term is off on them unless ``min_angle`` is given (it bounds their dihedral
#: angles): on the sample cube, 15 degrees raises the smallest dihedral angle from 7.9
#: to 13.4 degrees at about the same density ratio, but takes 2.3 times as long.
DEFAULT_MIN_ANGLE = {2: 30.0}
#: How boundary nodes of volume meshes move by default (``fixed`` is the paper's).
DEFAULT_BOUNDARY = "slide"


@dataclass(frozen=True)
class Options:
    """Parameters of the descent, preshape's defaults.

    The paper's plain descent is ``method="gradient", step_rule="paper"`` (each line
    search starts at ``step`` = c = 0.01).

    ``shape_weight`` is the weight beta of the angle term
    (:class:`~preshape_cli.shape.AngleShape`) added to the density term, and
    ``min_angle`` its threshold theta0 in degrees (None: ``DEFAULT_MIN_ANGLE`` by cell
    dimension, i.e. 30 for triangles and no term on tetrahedra); ``shape_weight=0`` is
    the paper's objective.
    """

    alpha_le: float = 0.02
    alpha_l2: float = 1.0
    mu: float = 1.0
    step: float = 0.01
    step_rule: str = "adaptive"
    step_growth: float = 2.0
    gtol: float = 1e-3
    ftol: float = 1e-3
    max_iter: int = 100
    armijo: float = 1e-4
    max_trials: int = 40
    volume_floor: float = 1e-3
    solver: str = "auto"
    metric_update: int = 0
    shape_weight: float = 100.0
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

    def angle_threshold(self, k: int) -> float | None:
        """theta0 in degrees of the angle term on k-simplices, or None: no angle term."""
        if self.shape_weight <= 0 or k < 2:  # segments (curves) have no angles
            return None
        return DEFAULT_MIN_ANGLE.get(k) if self.min_angle is None else self.min_angle
