"""Untangling folded meshes: the orientation, the untangling term (Taylor test), and
``preshape repair`` / ``optimize --untangle`` on folded families of the sample meshes.

Families: random interior node displacements (fixed seed, amplitude a fraction of the
local node size) that fold about 1 %, 5 % and 20 % of the cells of the square and the
disk with a hole (and 1 %, 5 % of a coarse cube), and the square's boundary pushed
down by 30 % (y -> 0.7 y on the boundary nodes) with the interior nodes left in place.
"""

from __future__ import annotations

import functools
import json
from dataclasses import replace

import numpy as np
import pytest
from helpers import SAMPLES, TAYLOR_T, invoke, sample_mesh, taylor_slope

from preshape_cli.geometry.orientation import orientation_signs, oriented_measures
from preshape_cli.geometry.topology import boundary_point_mask, folded_cells
from preshape_cli.io.read import read_mesh
from preshape_cli.io.write import write_mesh
from preshape_cli.targets.density import node_size
from preshape_cli.terms.untangle import UntangleTerm, local_beta

TARGET_2D = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"
TARGET_3D = "1+0.5*sin(2*pi*x)*cos(pi*y)+0.3*z"


def shaken_points(points: np.ndarray, cells: np.ndarray, amplitude: float,
                  seed: int = 1) -> np.ndarray:
    """Interior nodes moved by uniform random vectors in [-a h, a h]^d, h the node size."""
    h = node_size(points, cells)
    inner = ~boundary_point_mask(len(points), cells)
    move = np.random.default_rng(seed).uniform(-1, 1, points.shape) * amplitude * h[:, None]
    move[~inner] = 0.0
    return points + move


def write_points(mesh, points: np.ndarray, path) -> None:
    layout = mesh.points.copy()
    layout[:, : points.shape[1]] = points
    write_mesh(path, replace(mesh, points=layout), layout, {}, {})


@functools.cache
def coarse_cube(tmp_root: str) -> str:
    path = f"{tmp_root}/cube015.msh"
    assert invoke("sample", "cube", path, "--size", "0.15").exit_code == 0
    return path


def folded_input(tmp_path_factory, name: str, amplitude: float):
    """Write the folded mesh: sample ``name`` shaken by ``amplitude`` (``push``: the
    square's boundary pushed down); returns its path, the clean file and the fraction
    of folded cells."""
    root = tmp_path_factory.getbasetemp()
    clean = coarse_cube(str(root)) if name == "cube015" else str(SAMPLES / f"{name}.msh")
    mesh = read_mesh(clean)
    points, cells = _volume(mesh)
    if amplitude == "push":
        moved = points.copy()
        moved[boundary_point_mask(len(points), cells), 1] *= 0.7
        squashed = points * [1.0, 0.7]
        clean = str(root / "squashed.msh")
        write_points(mesh, squashed, clean)
    else:
        moved = shaken_points(points, cells, amplitude)
    path = root / f"{name}_{amplitude}.msh"
    write_points(mesh, moved, path)
    return str(path), clean, float(folded_cells(moved, cells).mean())


def _volume(mesh):
    from preshape_cli.domain.selection import select_cells

    selection = select_cells(mesh)
    return selection.points, selection.cells


#: (sample, amplitude, folded fraction range)
FAMILIES = [
    ("square", 0.7, (0.005, 0.02)),
    ("square", 0.87, (0.03, 0.08)),
    ("square", 1.25, (0.15, 0.25)),
    ("disk_with_hole", 0.75, (0.005, 0.02)),
    ("disk_with_hole", 0.9, (0.03, 0.08)),
    ("disk_with_hole", 1.25, (0.15, 0.25)),
    ("cube015", 0.9, (0.005, 0.02)),
    ("cube015", 1.65, (0.03, 0.08)),
    ("square", "push", (0.005, 0.02)),
]


def repair_json(path, out, *args):
    result = invoke("repair", path, out, "--json", "-q", *args)
    return result.exit_code, json.loads(result.stdout)


def on_boundary(name: str, amplitude, points: np.ndarray, nodes: np.ndarray) -> float:
    """Largest distance of ``nodes`` from the (deformed) input boundary."""
    x = points[nodes]
    if name == "disk_with_hole":
        outer = np.abs(np.hypot(x[:, 0], x[:, 1]) - 1.0)
        hole = np.abs(np.hypot(x[:, 0] - 0.35, x[:, 1] - 0.05) - 0.3)
        return float(np.minimum(outer, hole).max())
    top = 0.7 if amplitude == "push" else 1.0
    high = np.array([1.0, top, 1.0][: x.shape[1]])
    return float(np.minimum(np.abs(x), np.abs(x - high)).min(axis=1).max())


@pytest.mark.parametrize(("name", "amplitude", "fraction"), FAMILIES,
                         ids=[f"{n}-{a}" for n, a, _ in FAMILIES])
def test_repair_untangles_and_keeps_the_boundary(tmp_path_factory, tmp_path, name,
                                                 amplitude, fraction):
    path, _, folded = folded_input(tmp_path_factory, name, amplitude)
    assert fraction[0] <= folded <= fraction[1]
    code, summary = repair_json(path, tmp_path / "r.msh")
    assert code == 0, summary["message"]
    assert summary["folded_before"] > 0 and summary["folded_after"] == 0
    out = read_mesh(tmp_path / "r.msh")
    points, cells = _volume(out)
    assert not folded_cells(points, cells).any()
    boundary = np.flatnonzero(boundary_point_mask(len(points), cells))
    assert on_boundary(name, amplitude, points, boundary) < 1e-3
    assert summary["region_change"] < 1e-4  # the domain's measure (one region)
    assert summary["min_angle_after"] > 10.0


#: (sample, amplitude, target, largest difference of p1 and p99 from the clean run)
TRACKED = [
    ("square", 0.87, TARGET_2D, 0.02),
    ("square", 1.25, TARGET_2D, 0.02),
    ("disk_with_hole", 1.25, TARGET_2D, 0.03),
    ("square", "push", TARGET_2D, 0.02),
    ("cube015", 1.65, TARGET_3D, 0.06),
]


@functools.cache
def clean_run(path: str, target: str, out: str) -> dict:
    return json.loads(invoke("optimize", path, out, "--target", target, "--json",
                             "-q").stdout)


@pytest.mark.parametrize(("name", "amplitude", "target", "slack"), TRACKED,
                         ids=[f"{n}-{a}" for n, a, _, _ in TRACKED])
def test_optimize_after_repair_tracks_as_from_a_clean_mesh(tmp_path_factory, tmp_path, name,
                                                            amplitude, target, slack):
    path, clean, _ = folded_input(tmp_path_factory, name, amplitude)
    assert repair_json(path, tmp_path / "r.msh")[0] == 0
    repaired = json.loads(invoke("optimize", tmp_path / "r.msh", tmp_path / "o.vtu",
                                 "--target", target, "--json", "-q").stdout)
    reference = clean_run(clean, target, str(tmp_path_factory.getbasetemp() / "clean.vtu"))
    assert repaired["converged"] and reference["converged"]
    for key in ("density_ratio_p01", "density_ratio_p50", "density_ratio_p99"):
        assert repaired[key] == pytest.approx(reference[key], abs=slack), key


def test_optimize_untangle_reports_the_folds(tmp_path_factory, tmp_path):
    path, _, _ = folded_input(tmp_path_factory, "square", 0.87)
    refused = invoke("optimize", path, tmp_path / "o.vtu", "--target", TARGET_2D, "-q")
    assert refused.exit_code == 4
    assert refused.stderr.startswith("preshape: error: mesh has 225 inverted cells")
    result = invoke("optimize", path, tmp_path / "o.vtu", "--target", TARGET_2D, "-q",
                    "--json", "--untangle")
    summary = json.loads(result.stdout)
    assert result.exit_code == 0 and summary["target_met"]
    assert (summary["folded_before"], summary["folded_after"]) == (225, 0)
    assert summary["message"].startswith("untangled first: folded cells 225 -> 0; converged")
    clean = json.loads(invoke("optimize", SAMPLES / "square.msh", tmp_path / "c.vtu",
                              "--target", TARGET_2D, "-q", "--json").stdout)
    assert "folded_before" not in clean


def test_folds_left_exit_4_with_where(tmp_path_factory, tmp_path):
    path, _, _ = folded_input(tmp_path_factory, "square", 0.87)
    code, summary = repair_json(path, tmp_path / "r.msh", "--max-iter", "2")
    assert code == 4 and summary["folded_after"] > 0
    assert summary["stop_reason"] == "max_iter"
    x, y = summary["first_folded_centroid"]
    assert 0 < x < 1 and 0 < y < 1
    assert (tmp_path / "r.msh").exists()
    result = invoke("optimize", path, tmp_path / "o.vtu", "--untangle", "--max-iter", "2",
                    "-q")
    assert result.exit_code == 4
    assert result.stderr.startswith("preshape: error: untangling left ")
    assert "folded cells of 225 (first: cell " in result.stderr


def test_a_fold_of_fixed_nodes_is_held(tmp_path):
    """Two triangles of four boundary nodes, one folded over the other: with --boundary
    fixed nothing can move."""
    import meshio

    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.7, 0.6]])
    cells = [("triangle", np.array([[0, 1, 2], [0, 1, 3]]))]
    meshio.write(tmp_path / "fold.vtu", meshio.Mesh(points, cells))
    code, summary = repair_json(tmp_path / "fold.vtu", tmp_path / "r.vtu", "--boundary",
                                "fixed")
    assert code == 4 and summary["stop_reason"] == "held"
    assert summary["folded_after"] == 2


def test_orientation_signs_agree_with_folded_cells():
    for name in ("square.msh", "cube.msh"):
        points, cells = sample_mesh(name)
        mixed = cells.copy()
        mixed[::3] = mixed[::3, ::-1]  # numbered in both orientations: not folded
        signs = orientation_signs(points, mixed)
        assert (oriented_measures(points, mixed, signs) > 0).all()
        moved = shaken_points(points, cells, 0.9)
        taus = oriented_measures(moved, mixed, orientation_signs(moved, mixed))
        assert ((taus <= 0).sum() > 0) and folded_cells(moved, mixed).any()
        assert (taus <= 0)[folded_cells(moved, mixed)].mean() > 0.8


@pytest.mark.parametrize("name", ["square.msh", "cube.msh"])
def test_untangle_term_taylor_second_order(name):
    points, cells = sample_mesh(name)
    moved = shaken_points(points, cells, 0.9)
    signs = orientation_signs(moved, cells)
    term = UntangleTerm(cells, signs, local_beta(moved, cells),
                        float(np.mean(np.abs(oriented_measures(points, cells, signs)))))
    assert term.value(moved) > 0
    h = float(node_size(points, cells).min())
    for seed in (0, 1):
        v = h * np.random.default_rng(seed).uniform(-1, 1, points.shape)
        slope, residuals = taylor_slope(term.value, term.value_and_gradient, moved, v,
                                        TAYLOR_T[:6])
        assert slope == pytest.approx(2.0, abs=0.1), residuals
    assert term.value(points) == 0.0


def test_mean_ratio_power_taylor_second_order():
    from preshape_cli.terms.worst_cell import MeanRatioPower

    points, cells = sample_mesh("square.msh")
    moved = shaken_points(points, cells, 0.4)
    term = MeanRatioPower(moved, cells, 4.0)
    h = float(node_size(points, cells).min())
    v = 0.05 * h * np.random.default_rng(0).uniform(-1, 1, points.shape)
    slope, residuals = taylor_slope(term.value, term.value_and_gradient, moved, v,
                                    TAYLOR_T[:6])
    assert slope == pytest.approx(2.0, abs=0.1), residuals


def test_repair_raises_the_worst_angle_of_a_surface(tmp_path):
    """gmsh t13's remeshed surface (smallest angle 7.7 degrees, below the floor's 15):
    the worst-cell stage runs by default and keeps the nodes on the surface."""
    from helpers import ROOT

    code, summary = repair_json(ROOT / "tests" / "data" / "gmsh_t13_remeshed.msh",
                                tmp_path / "r.vtu")
    assert code == 0 and summary["folded_before"] == 0
    assert summary["min_angle_before"] < 8 and summary["min_angle_after"] >= 15
    assert summary["shape_deviation"] < 1e-9


def test_the_stl_with_slivers_is_repaired_and_then_tracked_to_a_tolerance(tmp_path):
    """gmsh t13's STL data (smallest angle 0.7 degrees): the repair at least doubles it,
    and the density tracking from the repaired surface stops at a tolerance. (It ended
    with line_search_failed when the projection of a node near a far-bulging patch
    jumped 0.58 away from the iterate at every short step.)"""
    from helpers import ROOT

    repaired = tmp_path / "r.vtu"
    code, summary = repair_json(ROOT / "tests" / "data" / "gmsh_t13_data.stl", repaired)
    assert code == 0
    assert summary["min_angle_after"] >= 2 * summary["min_angle_before"]
    assert summary["shape_deviation"] < 1e-9
    result = invoke("optimize", str(repaired), str(tmp_path / "o.vtu"), "--json", "-q",
                    "--target", "1")
    out = json.loads(result.stdout)
    assert result.exit_code == 0 and out["stop_reason"] in ("ftol", "gtol", "target_met")
    assert out["min_angle_after"] >= out["min_angle_before"]


def test_a_worst_cell_held_by_fixed_nodes_is_named(tmp_path):
    """VTK's bunny (smallest angle 4.7 degrees) has its worst triangle on its open
    boundary, all three nodes fixed: the repair cannot raise it and says which cell."""
    from helpers import ROOT

    code, summary = repair_json(ROOT / "tests" / "data" / "Bunny.vtp", tmp_path / "r.vtu")
    assert code == 0
    assert summary["min_angle_after"] == pytest.approx(summary["min_angle_before"])
    assert summary["worst_cell_held"] == 102
    assert "cell 102" in summary["message"] and "nodes fixed" in summary["message"]
    code, summary = repair_json(ROOT / "tests" / "data" / "gmsh_t13_remeshed.msh",
                                tmp_path / "t13.vtu")
    assert summary["worst_cell_held"] is None


@functools.cache
def cube012(tmp_root: str) -> str:
    """The sample cube at cell size 0.12: smallest dihedral angle 9.8 degrees, below the
    angle floor's default cap of 10."""
    path = f"{tmp_root}/cube012.msh"
    assert invoke("sample", "cube", path, "--size", "0.12").exit_code == 0
    return path


def optimize_json(path, out, *args):
    result = invoke("optimize", str(path), str(out), "--json", "-q", *args)
    return result.exit_code, json.loads(result.stdout)


def test_optimize_raises_a_tetrahedral_meshs_worst_dihedral_first(tmp_path_factory, tmp_path):
    """--worst-cells auto on tetrahedra below the floor's cap: the worst-cell stage
    first (9.8 -> 23.4 degrees, measured), then the tracking, whose floor keeps the
    smallest dihedral >= 10 (without the stage it stays at the input's 9.8); the density
    follows the target as well as from IN."""
    path = cube012(str(tmp_path_factory.mktemp("cube012")))
    code, improved = optimize_json(path, tmp_path / "a.vtu", "--target", TARGET_3D)
    assert code in (0, 9)
    worst = improved["worst_cells"]
    assert not worst["kept"] and worst["min_angle_before"] < 10 <= worst["min_angle_after"]
    assert improved["min_angle_before"] == pytest.approx(worst["min_angle_after"])
    assert improved["min_angle_after"] >= 10 - 1e-6
    assert improved["message"].startswith("worst cells improved first: smallest angle 9.8")
    code, kept = optimize_json(path, tmp_path / "b.vtu", "--target", TARGET_3D,
                               "--worst-cells", "keep")
    assert "worst_cells" not in kept and kept["min_angle_after"] < 10
    for key in ("density_ratio_p01", "density_ratio_p99"):
        assert improved[key] == pytest.approx(kept[key], abs=0.05), key


def test_worst_cells_auto_leaves_triangles_to_the_angle_term(tmp_path):
    """The distorted square (12.2 degrees, below the triangles' cap of 15): auto keeps it
    (the angle term raises it to 28.6 itself); improve runs the stage."""
    square = SAMPLES / "distorted_square.msh"
    code, auto = optimize_json(square, tmp_path / "a.vtu")
    assert code == 0 and "worst_cells" not in auto and auto["min_angle_after"] > 25
    code, improve = optimize_json(square, tmp_path / "b.vtu", "--worst-cells", "improve")
    assert improve["worst_cells"]["min_angle_after"] > improve["worst_cells"]["min_angle_before"]


def test_worst_cells_improve_needs_the_serial_backend():
    from preshape_cli.errors import OptionError
    from preshape_cli.options import Options

    with pytest.raises(OptionError, match="--worst-cells improve"):
        Options(backend="petsc", worst_cells="improve")
    assert Options(backend="petsc").worst_cells == "auto"


def test_zero_area_cells_with_distinct_vertices_are_lifted(tmp_path):
    """Seven triangles of the sample square flattened (a vertex moved onto the middle of
    its opposite edge, as a CAD export's collinear triangles): optimize refuses them in
    one line; repair lifts them (their infinite stiffness in the metric had made its
    factorisation fail, then frozen their nodes)."""
    mesh = read_mesh(SAMPLES / "square.msh")
    cells = mesh.blocks[[kind for kind, _ in mesh.blocks].index("triangle")][1]
    points = mesh.points[:, :2].copy()
    inner = ~boundary_point_mask(len(points), cells)
    flattened = 0
    for a, b, c in cells[::700]:
        if inner[c]:
            points[c] = 0.5 * (points[a] + points[b])
            flattened += 1
    assert flattened == 7
    path = tmp_path / "flat.msh"
    write_points(mesh, points, path)
    refused = invoke("optimize", str(path), str(tmp_path / "o.vtu"))
    assert refused.exit_code == 4 and "zero-volume cells" in refused.stderr
    code, summary = repair_json(path, tmp_path / "r.msh")
    assert code == 0 and summary["folded_after"] == 0
    assert summary["min_angle_before"] == pytest.approx(0.0, abs=1e-6)
    assert summary["min_angle_after"] > 15
