"""Issue 14: an honest last line and exit code, and the quality floor (do no harm to the
smallest angle and the radius ratio by default)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import ROOT, SAMPLES, invoke

from preshape_cli.api import optimize
from preshape_cli.errors import EXIT_STALLED
from preshape_cli.geometry.simplices import cell_angles, radius_ratio
from preshape_cli.io.read import read_mesh
from preshape_cli.options import Options, Problem
from preshape_cli.problem.build import prepare
from preshape_cli.run.summary import summarize
from preshape_cli.solve.descent import PROGRESS, Descent
from preshape_cli.solve.floor import (
    DEFAULT_ANGLE_FLOOR,
    angle_and_ratio,
    quality_floor,
    smallest_angle,
)
from preshape_cli.solve.outcome import StopReason

SQUARE = SAMPLES / "distorted_square.msh"
CUBE_TARGET = "1+0.8*sin(2*pi*x)*sin(pi*y)"
DATA = ROOT / "tests" / "data"
GRADED = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"
#: Tiny steps of the paper's descent and a loose ftol: a tolerance is met after
#: FTOL_WINDOW iterations while J has hardly moved.
NO_PROGRESS = ("--method", "gradient", "--step-rule", "paper", "--step", "1e-10",
               "--ftol", "0.5", "--gtol", "0")


def run_json(*args):
    result = invoke("optimize", *args, "--json")
    return result, json.loads(result.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def stalled(tmp_path_factory):
    out = tmp_path_factory.mktemp("stalled") / "out.vtu"
    return run_json(SQUARE, out, "--target", GRADED, *NO_PROGRESS)


def test_stalled_has_its_own_exit_code(stalled):
    result, summary = stalled
    assert result.exit_code == EXIT_STALLED == StopReason.STALLED.exit_code == 9
    assert summary["stop_reason"] == "stalled" and summary["exit_code"] == EXIT_STALLED
    assert summary["converged"] is False
    assert summary["J0"] - summary["J"] < PROGRESS * summary["J0"]


def test_converged_never_appears_without_progress(stalled):
    """The last line says "stalled", never "converged", on a run whose J fell < 1%."""
    result, summary = stalled
    last = result.stderr.strip().splitlines()[-1].split("; wrote ")[0]
    assert "converged" not in last and last.startswith("stalled:")
    assert "target not met" in last and "outside [0.90, 1.10]" in last


def test_progress_is_the_density_terms():
    """gmsh t13's remeshed part (input radius ratio 0.039) with a relative target: J
    falls 225 times by the angle term alone while the density term rises (1.20e-7 ->
    1.33e-7, measured): stalled, not converged."""
    target = "g*(1+3*exp(-((x-(-13.5))**2+(y-(4.0772))**2+(z-(-175.891))**2)/324))"
    r = optimize(DATA / "gmsh_t13_remeshed.msh", target=target)
    density = r.problem.density
    assert r.J0 / r.J > 100
    assert density.value(r.points) > density.value(r.problem.points0)
    assert r.stop_reason == StopReason.STALLED and not r.converged


@pytest.mark.parametrize("args", [
    (), ("--target", GRADED), NO_PROGRESS, ("--target", GRADED, *NO_PROGRESS),
    ("--max-iter", "3"), ("--ftol", "0.2"), ("--gtol", "0.99")])
def test_converged_only_with_progress_or_at_the_floor(args, tmp_path):
    """Whatever the settings: exit 0 and "converged" only when J fell by >= 1% or J0
    was at its floor."""
    result, summary = run_json(SQUARE, tmp_path / "out.vtu", *args)
    last = result.stderr.strip().splitlines()[-1] if result.stderr.strip() else ""
    last = last.split("; wrote ")[0]  # the output path may contain anything
    progressed = summary["J0"] - summary["J"] >= PROGRESS * summary["J0"]
    if result.exit_code == 0:
        assert progressed or summary["stop_reason"] == "stationary", summary
    if "converged" in last:
        assert progressed, last


def test_a_run_that_starts_at_its_floor_converges(tmp_path):
    """The input's own density g as the target (``--max-iter 0`` writes g, then
    ``--target-field g``) on a mesh whose angles leave the angle term at 0: J0 is at its
    floor, so the run converges (exit 0) although J cannot fall by 1%."""
    start = tmp_path / "g.vtu"
    assert invoke("optimize", SAMPLES / "square.msh", start, "--max-iter", "0", "-q").exit_code == 6
    result, summary = run_json(start, tmp_path / "out.vtu", "--target-field", "g", "-q")
    assert result.exit_code == 0, summary
    assert summary["stop_reason"] in ("gtol", "ftol", "stationary")
    assert summary["target_met"] is True


def test_summary_says_whether_the_target_is_met(tmp_path):
    result, summary = run_json(SQUARE, tmp_path / "out.vtu", "-q")
    assert result.exit_code == 0
    assert summary["target_met"] is True and summary["tolerance"] == 0.1
    assert summary["held_back_by"] == []
    assert 0.9 <= summary["density_ratio_p01"] and summary["density_ratio_p99"] <= 1.1
    assert summary["min_angle_before"] < summary["min_angle_after"]
    loose = invoke("optimize", SQUARE, tmp_path / "o2.vtu", "--target", GRADED,
                   "--tolerance", "0.2")
    assert "target met: carried density ratio" in loose.stderr.splitlines()[-1]
    assert "within [0.80, 1.20]" in loose.stderr.splitlines()[-1]


def test_the_angle_term_is_named_when_it_holds_the_density_back(tmp_path):
    """A 40 degree threshold on the graded target: the density misses the band and the
    last line names the options that trade it."""
    result, summary = run_json(SQUARE, tmp_path / "out.vtu", "--target", GRADED,
                               "--min-angle", "40")
    assert summary["target_met"] is False
    assert "angle_term" in summary["held_back_by"]
    last = result.stderr.strip().splitlines()[-1]
    assert "--min-angle" in last and "--shape-weight" in last


# ------------------------------------------------------------------- quality floor


def random_cells(k: int, n: int = 200, seed: int = 0):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n * (k + 1), k))
    return points, np.arange(n * (k + 1)).reshape(n, k + 1)


@pytest.mark.parametrize("k", [2, 3])
def test_angle_and_ratio_match_the_geometry_functions(k):
    points, cells = random_cells(k)
    cosine, ratio = angle_and_ratio(points, cells)
    angles = cell_angles(points, cells).min(axis=1)
    np.testing.assert_allclose(np.degrees(np.arccos(np.clip(cosine, -1, 1))), angles,
                               atol=1e-8)
    np.testing.assert_allclose(ratio, radius_ratio(points, cells), rtol=1e-10, atol=1e-14)


def test_surface_triangles_angles_in_3d():
    points, cells = random_cells(3)
    tri = cells[:, :3]
    cosine, ratio = angle_and_ratio(points, tri)
    np.testing.assert_allclose(np.degrees(np.arccos(np.clip(cosine, -1, 1))),
                               cell_angles(points, tri).min(axis=1), atol=1e-8)
    np.testing.assert_allclose(ratio, radius_ratio(points, tri), rtol=1e-10, atol=1e-14)


def test_degenerate_cells_are_below_any_floor():
    points = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    cosine, ratio = angle_and_ratio(points, np.array([[0, 1, 2]]))
    assert cosine[0] >= 1.0 - 1e-12 and ratio[0] == 0.0


def test_floor_is_off_for_the_papers_problem_and_with_zero():
    mesh = read_mesh(SQUARE)
    paper = prepare(mesh, boundary="fixed").problem
    assert quality_floor(paper, Options(shape_weight=0)) is None
    assert quality_floor(paper, Options(angle_floor=0)).angle == 0
    assert quality_floor(paper, Options(angle_floor=0, radius_ratio_floor=0)) is None
    assert quality_floor(paper, Options(shape_weight=0, angle_floor=5)) is not None
    assert quality_floor(paper, Options(shape_weight=0, radius_ratio_floor=0.2)) is not None
    floor = quality_floor(prepare(mesh).problem, Options(shape_weight=0))
    assert floor.angle == min(floor.input_angle, DEFAULT_ANGLE_FLOOR[2])


@pytest.fixture(scope="module")
def coarse_cube(tmp_path_factory) -> str:
    """The sample cube at cell size 0.12 (smallest dihedral angle 9.8 degrees): the
    floor's cases in 2 s a run instead of 25 s on the sample cube."""
    path = str(tmp_path_factory.mktemp("cube") / "cube012.msh")
    assert invoke("sample", "cube", path, "--size", "0.12").exit_code == 0
    return path


@pytest.fixture(scope="module")
def cube_runs(coarse_cube):
    return {name: optimize(coarse_cube, target=CUBE_TARGET, **kw)
            for name, kw in (("default", {}), ("off", {"angle_floor": 0, "radius_ratio_floor": 0}))}


def test_cube_keeps_the_floor_by_default(cube_runs):
    """Tetrahedra: without the floor the coarse cube's smallest dihedral angle falls from
    9.8 to 6.1 degrees; with it (default) it stays >= min(input, 10 degrees), the
    radius ratio >= half the input's, no iterate inverts, and the run still converges."""
    run = cube_runs["default"]
    points0, cells = run.problem.points0, run.problem.tracked_cells
    before, after = smallest_angle(points0, cells), smallest_angle(run.points, cells)
    assert after >= min(before, DEFAULT_ANGLE_FLOOR[3]) - 1e-6
    assert radius_ratio(run.points, cells).min() >= 0.5 * radius_ratio(points0, cells).min()
    assert all(r.inverted_cells == 0 for r in run.history)
    assert run.converged and run.J0 / run.J >= 10
    off = cube_runs["off"]
    assert smallest_angle(off.points, cells) < DEFAULT_ANGLE_FLOOR[3]


def test_every_iterate_keeps_the_floor(cube_runs):
    """The floor is a property of each accepted iterate, not only of the output."""
    run = cube_runs["default"]
    cells = run.problem.tracked_cells
    floor = min(smallest_angle(run.problem.points0, cells), DEFAULT_ANGLE_FLOOR[3])
    kept = []
    descent = Descent(run.problem, Options())
    assert descent.floor.angle == pytest.approx(floor)
    for record in run.history[:: max(1, len(run.history) // 5)]:
        kept.append(smallest_angle(record.points, cells) >= floor - 1e-6)
    assert all(kept)


def test_floor_is_named_when_it_holds_the_density_back(cube_runs, coarse_cube, tmp_path):
    """On the cube the floor refuses steps until the end and the density misses the
    band: the summary and last line name it and the option that lowers it."""
    summary = summarize(cube_runs["default"], coarse_cube, tmp_path / "out.vtu", 0.0)
    assert summary.min_angle_after >= min(summary.min_angle_before, 10.0) - 1e-6
    assert cube_runs["default"].diagnosis["floor_refusals"] > 0
    assert not summary.target_met
    assert {"angle_floor", "radius_ratio_floor"} & set(summary.held_back_by)
    assert "-floor" in summary.message
    assert summary.as_dict()["held_back_by"] == summary.held_back_by


T5 = DATA / "gmsh_t5.msh"
#: A Gaussian refinement in gmsh_t5's bounding box [0, 1]^3.
T5_TARGET = "1+8*exp(-20*((x-0.5)**2+(y-0.5)**2+(z-0.5)**2))"


def test_gmsh_t5_does_not_collapse():
    """gmsh's tutorial t5 (14079 tets, point refinements), a Gaussian target, defaults:
    without the floor its smallest dihedral angle fell from 11.4 to 0.8 degrees and its
    radius ratio from 0.30 to 0.0007; with it both stay at the floor, no iterate
    inverts, and the exit code is honest about the progress."""
    run = optimize(T5, target=T5_TARGET)
    points0, cells = run.problem.points0, run.problem.tracked_cells
    before = smallest_angle(points0, cells)
    assert before == pytest.approx(11.44, abs=0.01)
    assert smallest_angle(run.points, cells) >= min(before, DEFAULT_ANGLE_FLOOR[3]) - 1e-6
    assert radius_ratio(run.points, cells).min() >= 0.5 * radius_ratio(points0, cells).min()
    assert all(r.inverted_cells == 0 for r in run.history)
    if run.converged:
        assert run.J0 - run.J >= PROGRESS * run.J0


def test_converged_needs_the_sliding_nodes_on_their_geometry(monkeypatch, tmp_path):
    """A projection that leaves sliding nodes 1e-5 off their boundary (a bug like t13's
    projector) must not end "converged": the geometry figure is checked first."""
    from preshape_cli.domain.boundary import BoundarySlider

    original = BoundarySlider.project

    def leaky(self, points):
        out = original(self, points)
        out[self.sliding_nodes] += 1e-5 * self.normals(out)[self.sliding_nodes]
        return out

    result, summary = run_json(SAMPLES / "square.msh", tmp_path / "ok.vtu", "--target",
                               "1+x")
    assert summary["stop_reason"] in ("gtol", "ftol") and summary["shape_deviation"] < 1e-12
    assert summary["polygon_deviation"] < 1e-12  # the square's sides are straight
    monkeypatch.setattr(BoundarySlider, "project", leaky)
    result, summary = run_json(SAMPLES / "square.msh", tmp_path / "off.vtu", "--target",
                               "1+x")
    assert summary["stop_reason"] == StopReason.OFF_GEOMETRY.value
    assert result.exit_code == StopReason.OFF_GEOMETRY.exit_code != 0
    assert summary["shape_deviation"] >= 9e-6 and not summary["converged"]
    assert "left their input geometry" in result.stderr.splitlines()[-1]


@pytest.mark.parametrize("name,target,warned", [
    ("gmsh_t4.msh", None, True),  # refined around its holes: spread 11.6
    ("naca0012_5deg_6814.su2", None, True),  # a boundary-layer grading: spread 7e3
    ("naca0012_5deg_6814.su2", "g*(1+x**2)", False),  # a target was given
    ("mmg_multimat2d.mesh", None, False),  # about uniform: spread 1.6
])
def test_a_graded_input_without_a_target_gets_a_note(name, target, warned, tmp_path):
    """Without a target a graded input keeps its grading (the default target is g) and
    the run says so before it starts, naming the relative targets and --target 1."""
    from preshape_cli.api import optimize_file

    notes = []
    optimize_file(DATA / name, tmp_path / "out.vtu", Problem(target=target),
                  Options(max_iter=0), notify=notes.append)
    graded = [n for n in notes if "IN is graded" in n]
    assert bool(graded) == warned
    if warned:
        assert "--target 'g*" in graded[0] and "--target 1" in graded[0]
        assert len(graded[0].splitlines()) == 1


@pytest.mark.parametrize("name", ["gmsh_t4.msh", "naca0012_5deg_6814.su2"])
def test_a_graded_input_without_a_target_is_not_harmed(name):
    """Defaults, no target, on a graded real mesh. The uniform default used to undo the
    grading: NACA0012 after 30 iterations halved its worst radius ratio (0.566 ->
    0.283) for a density ratio of 0.40..473, exit 6; gmsh t4 0.706 -> 0.412, 0.46..2.12.
    Now the target is g: t4 is stationary (0 iterations, nodes unchanged), NACA0012
    converges with its density kept (0.999..1.001) and its worst angle raised by the
    angle term (27.4 -> 28.6 degrees), the radius ratio unchanged (measured)."""
    r = optimize(DATA / name, max_iter=30)
    assert r.converged and r.stop_reason.exit_code == 0
    assert r.problem.target.description == "g"
    cells = r.problem.tracked_cells
    assert radius_ratio(r.points, cells).min() >= radius_ratio(r.problem.points0,
                                                               cells).min() - 1e-9
    assert cell_angles(r.points, cells).min() >= cell_angles(r.problem.points0,
                                                             cells).min() - 1e-9
    ratio = r.cell_fields()["density_ratio"]
    assert 0.99 <= np.percentile(ratio, 1) and np.percentile(ratio, 99) <= 1.01


@pytest.mark.parametrize("name", ["skfem_ex28.msh", "mmg_multimat2d.mesh"])
def test_without_a_target_the_worst_cell_keeps_the_inputs(name):
    """Defaults, no target, on an ungraded real mesh: the uniform default target, and
    nobody asked for it, so no cell ends worse than the input's worst. Before, with the
    floors of a given target (15 degrees, half the radius ratio), 30 iterations took
    ex28's worst radius ratio 0.789 -> 0.548 and smallest angle 40.0 -> 29.8 degrees,
    multi-mat's 0.627 -> 0.494, for nearly the same density (0.958..1.075 and
    0.972..1.078; measured now 0.954..1.094 and 0.970..1.080). With a target the
    trade is the user's: the targeted floors apply."""
    r = optimize(DATA / name, max_iter=30)
    assert r.converged and r.problem.target.description == "1"
    cells, points0 = r.problem.tracked_cells, r.problem.points0
    assert radius_ratio(r.points, cells).min() >= radius_ratio(points0, cells).min() * (1 - 1e-9)
    assert cell_angles(r.points, cells).min() >= cell_angles(points0, cells).min() - 1e-9
    ratio = r.cell_fields()["density_ratio"]
    assert 0.90 <= np.percentile(ratio, 1) and np.percentile(ratio, 99) <= 1.10
    targeted = optimize(DATA / name, target="1", max_iter=30)
    assert radius_ratio(targeted.points, cells).min() < 0.9 * radius_ratio(points0, cells).min()


def test_an_ungraded_input_without_a_target_is_made_uniform():
    assert optimize(SAMPLES / "distorted_square.msh", max_iter=0).problem.target.description == "1"


def test_optimize_file_writes_out_without_a_notify_callback(tmp_path):
    """The Python API's ``optimize_file`` with no ``notify`` wrote no OUT at all (the
    write sat in the expression that fed the notes to ``notify``)."""
    from preshape_cli.api import optimize_file

    out = tmp_path / "out.vtu"
    summary = optimize_file(SAMPLES / "square.msh", out, Problem(), Options(max_iter=1))
    assert out.exists()
    assert read_mesh(out).points.shape[0] == summary.nodes


def test_the_summary_separates_the_density_term_from_j(tmp_path):
    """SU2's NACA0012 with defaults (target g: the density term starts at 0): J fell 88
    times by the angle term alone (smallest angle 27.4 -> 28.6) while the density term
    rose from 0 to 3.7e-8 (ratio 0.999..1.001), and the last line said only "J 7.6507e-06
    -> 8.7155e-08". The summary has the density term (density_J0, density_J) and the
    last line names it whenever J has other terms."""
    result = invoke("optimize", DATA / "naca0012_5deg_6814.su2", tmp_path / "out.vtu",
                    "--max-iter", "30", "--json")
    summary = json.loads(result.stdout)
    assert summary["density_J0"] == 0.0 and summary["density_J"] > 0.0
    assert summary["J"] < summary["J0"] / 10
    assert f"(the density term {summary['density_J0']:.4e} ->" in result.stderr.splitlines()[-1]


def test_the_last_line_says_what_a_run_without_a_target_changed(tmp_path):
    """The owner's reading of NACA0012 with defaults: "J0/J 87.8, ratio 1.00..1.00, min
    quality 0.566 -> 0.566", and nothing said what the 14 iterations did. Without a
    target (g: the grading kept) they improve the cells below the shape threshold: the
    smallest angle went 27.4 -> 28.6 degrees. The last line names the worst cell before
    -> after (the smallest angle, dihedral for tetrahedra, and radius ratio); the JSON
    has that line (``message``) and the notes (``notes``: here what the target is), so
    that a script reading the JSON alone (gmsh t4: 0 iterations, J 0 -> 0, stationary)
    sees why."""
    result = invoke("optimize", DATA / "naca0012_5deg_6814.su2", tmp_path / "out.vtu",
                    "--max-iter", "30", "--json")
    summary = json.loads(result.stdout)
    last = result.stderr.splitlines()[-1]
    assert summary["message"] == last
    assert "smallest angle 27.4 -> 28.6 deg, smallest radius ratio 0.566 -> 0.566;" in last
    assert summary["notes"][-1].startswith("note: IN is graded")
    assert all(note in result.stderr for note in summary["notes"])
    t4 = invoke("optimize", DATA / "gmsh_t4.msh", tmp_path / "t4.vtu", "--json", "-q")
    summary = json.loads(t4.stdout)
    assert t4.stderr == "" and summary["stop_reason"] == "stationary"
    assert summary["message"].startswith("converged: the input is already stationary")
    assert "smallest angle 33.3 -> 33.3 deg" in summary["message"]
    assert any("the target is g" in note for note in summary["notes"])
    tets = invoke("optimize", DATA / "tetraMesh.vtk", tmp_path / "tets.vtu", "--json",
                  "--max-iter", "2", "-q")
    assert "smallest dihedral angle 41.7 -> " in json.loads(tets.stdout)["message"]


def test_without_other_terms_the_last_line_has_j_only(tmp_path):
    result = invoke("optimize", SAMPLES / "square.msh", tmp_path / "out.vtu", "--max-iter",
                    "2", "--shape-weight", "0", "--boundary", "fixed", "--target", "1+x",
                    "--json")
    summary = json.loads(result.stdout)
    assert summary["density_J0"] == summary["J0"] and summary["density_J"] == summary["J"]
    assert "density term" not in result.stderr
