"""docs/paper/: the committed reproduction report agrees with results.json, with the
suite's thresholds, and with a fresh run of the 2D uniform case with preshape's defaults
(``make paper`` rebuilds)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from preshape_cli.api import optimize

ROOT = Path(__file__).resolve().parents[1]
PAPER_DIR = ROOT / "docs" / "paper"
REPORT = PAPER_DIR / "REPORT.md"
RESULTS = PAPER_DIR / "results.json"
HINT = "run `make paper` to regenerate docs/paper/"


@pytest.fixture(scope="module")
def results() -> dict:
    assert RESULTS.is_file(), HINT
    return json.loads(RESULTS.read_text())


@pytest.fixture(scope="module")
def report() -> str:
    assert REPORT.is_file(), HINT
    return REPORT.read_text()


def tables(text: str):
    """(section, header keys, rows) for each table after a ``<!-- results: X -->`` marker."""
    lines = text.splitlines()
    for i, line in enumerate(lines):
        marker = re.fullmatch(r"<!-- results: (\w+) -->", line.strip())
        if not marker:
            continue
        header = [c.strip() for c in lines[i + 1].strip().strip("|").split("|")]
        keys = [m.group(1) if (m := re.search(r"\(`([^`]+)`\)$", c)) else None
                for c in header]
        rows = []
        for row in lines[i + 3:]:
            if not row.startswith("|"):
                break
            cells = [c.strip() for c in row.strip().strip("|").split("|")]
            assert len(cells) == len(header), row
            key = re.search(r"`(\w+)`$", cells[0])
            assert key, row
            rows.append((key.group(1), cells))
        yield marker.group(1), keys, rows


def same(cell: str, value) -> bool:
    if value is None:
        return cell == "n/a"
    if isinstance(value, bool):
        return cell == ("yes" if value else "no")
    if isinstance(value, (int, float)):
        return math.isclose(float(cell), value, rel_tol=1e-3, abs_tol=1e-300)
    return cell == str(value)


def test_report_tables_equal_results(report, results):
    checked = 0
    sections = set()
    for section, keys, rows in tables(report):
        sections.add(section)
        data = results[section]
        for field, cells in rows:
            for key, cell in zip(keys, cells):
                if key is None:
                    continue
                assert same(cell, data[key][field]), (section, key, field, cell,
                                                      data[key][field])
                checked += 1
    assert sections == {"runs", "decomposition", "example1", "distortions",
                        "distortion_spread"}
    assert checked > 200


def test_report_figures_exist_and_are_small(report, results):
    for name in results["figures"].values():
        path = PAPER_DIR / name
        assert path.is_file(), name
        assert path.stat().st_size < 250_000, name
        assert f"]({name})" in report, name
    assert len(results["figures"]) >= 10


def test_results_meet_the_suites_thresholds(results):
    runs = results["runs"]
    for kind in ("lbfgs", "defaults"):
        uniform, graded = runs[f"uniform_{kind}"], runs[f"graded_{kind}"]
        assert uniform["stop_reason"] in ("gtol", "ftol")
        assert uniform["J_drop"] >= 25
        assert 0.93 <= uniform["ratio_p1"] and uniform["ratio_p99"] <= 1.07
        assert graded["stop_reason"] in ("gtol", "ftol")
        assert graded["J_drop"] >= 20
        assert 0.90 <= graded["ratio_p1"] and graded["ratio_p99"] <= 1.15
    for run in (runs["uniform_defaults"], runs["graded_defaults"]):  # issue 8
        assert run["min_angle_after"] >= 20 and run["angle_p1_after"] >= 28
    assert runs["sphere_defaults_mesh"]["min_angle_after"] > runs["sphere_lbfgs_mesh"][
        "min_angle_after"]
    assert runs["sphere_defaults_mesh"]["shape_deviation_max"] <= 1e-10
    sphere = runs["sphere_lbfgs_mesh"]
    assert sphere["J_drop"] >= 10
    assert sphere["shape_deviation_max"] <= 1e-10
    assert runs["sphere_paper_mesh"]["shape_deviation_max"] <= 1e-10
    assert runs["sphere_lbfgs_none"]["shape_deviation"] > 1e-6
    assert runs["sphere_lbfgs_full"]["shape_deviation"] > 1e-6
    assert all(run["max_inverted_cells"] == 0 for run in runs.values())
    assert all(run["J"] < run["J0"] for run in runs.values())
    assert results["decomposition"]["sum_error_relative"] <= 1e-10
    assert results["decomposition"]["normal"]["max_on_sphere"] > 0
    for case in results["example1"].values():
        assert case["error_n800"] < 1e-2 and case["rate"] >= 0.9
    assert len(results["distortions"]) >= 6  # >= 3 distortions, defaults and tight


def test_uniform_default_run_is_reproduced(results):
    committed = results["runs"]["uniform_defaults"]
    result = optimize(ROOT / "sample_meshes" / "distorted_square.msh")
    assert result.iterations == committed["iterations"], HINT
    assert result.stop_reason == committed["stop_reason"], HINT
    assert result.J0 == pytest.approx(committed["J0"], rel=1e-9), HINT
    assert result.J == pytest.approx(committed["J"], rel=1e-9), HINT
