"""The pure parts of ``bench/front.py`` (the grid's keywords, bounds, labels); the
benchmark itself runs with ``make bench BENCH_ARGS="--only front"``."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "bench"))

import front  # noqa: E402


def row(**fields) -> dict:
    base = {"exit_code": 0, "ratio_p01": 0.95, "ratio_p99": 1.05, "min_angle": 25.0,
            "angle_p01": 29.0, "J_drop": 10.0, "min_angle_before": 27.4}
    return {**base, **fields}


def test_keywords():
    assert front.keywords("lbfgs", 25.0, 0.5) == {"method": "lbfgs", "min_angle": 25.0,
                                                  "radius_ratio_floor": 0.5}
    assert front.keywords("gauss-newton", "lower", 0.0)["min_angle_rule"] == "lower"
    assert "min_angle" not in front.keywords("lbfgs", None, 0.5)


def test_bounds():
    assert front.bounds_hold("disk", row())
    assert not front.bounds_hold("disk", row(exit_code=6))
    assert not front.bounds_hold("disk", row(ratio_p99=1.2))
    assert not front.bounds_hold("disk", row(min_angle=17.9))
    assert front.bounds_hold("naca", row(min_angle=15.0))
    assert not front.bounds_hold("naca", row(J_drop=2.0))
    assert front.bounds_hold("square-uniform", row())
    assert not front.bounds_hold("square-graded", row(angle_p01=27.0))
    assert front.bounds_hold("cube", row()) is None


def test_theta_label():
    assert front.theta_label({"min_angle_changes": None, "threshold": 20.0}) == "20"
    assert front.theta_label({"min_angle_changes": None, "threshold": None}) == "-"
    assert front.theta_label({"min_angle_changes": [(0, 30.0), (20, 25.0)],
                              "threshold": "lower"}) == "lower 30>25"
