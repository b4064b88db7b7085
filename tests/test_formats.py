"""Meshes as users have them: cells numbered in either orientation, mixed and
non-simplex meshes, reader fallbacks, round trips in the input's format, ``convert``."""

from __future__ import annotations

import json
from pathlib import Path

import meshio
import numpy as np
import pytest
from helpers import SAMPLES, invoke

from preshape_cli.errors import MeshError
from preshape_cli.geometry import folded_cells, signed_cell_volumes
from preshape_cli.mesh_io import read_mesh, select_cells
from preshape_cli.mesh_quality import mesh_info
from preshape_cli.problem import check_input_cells

DATA = Path(__file__).resolve().parent / "data"


def flipped_half(source: Path, out: Path) -> tuple[str, np.ndarray]:
    """Write ``source``'s top-dimensional simplices with every other cell's node order
    reversed; returns the cell type and the written cells."""
    mesh = meshio.read(source)
    kind = "tetra" if "tetra" in mesh.cells_dict else "triangle"
    cells = mesh.cells_dict[kind].copy()
    cells[::2] = cells[::2, ::-1]
    meshio.write(out, meshio.Mesh(mesh.points, [(kind, cells)]))
    return kind, cells


@pytest.mark.parametrize("sample", ["lshape.msh"])
def test_half_flipped_sample_optimizes_and_keeps_its_cells(tmp_path, sample):
    given = tmp_path / "flipped.vtu"
    kind, cells = flipped_half(SAMPLES / sample, given)
    out = tmp_path / "out.vtu"
    result = invoke("optimize", given, out, "-q", "--json", "--target", "1+x")
    assert result.exit_code == 0, result.stderr
    written = meshio.read(out)
    assert np.array_equal(written.cells_dict[kind], cells)
    points = written.points[:, :2] if kind == "triangle" else written.points
    before = np.sign(signed_cell_volumes(meshio.read(given).points[:, :points.shape[1]], cells))
    assert np.array_equal(np.sign(signed_cell_volumes(points, cells)), before)
    assert json.loads(result.stdout)["inverted_cells"] == 0


def test_tetramesh_with_mixed_numbering_optimizes(tmp_path):
    out = tmp_path / "out.vtu"
    result = invoke("optimize", DATA / "tetraMesh.vtk", out, "-q", "--target",
                    "1+3*exp(-(x*x+y*y+z*z)/25)")
    assert result.exit_code == 0, result.stderr
    assert np.array_equal(meshio.read(out).cells_dict["tetra"],
                          meshio.read(DATA / "tetraMesh.vtk").cells_dict["tetra"])


@pytest.mark.parametrize("name", ["tetraMesh.vtk", "skfem_ex28.msh"])
def test_mixed_numbering_is_a_note_in_info_not_inverted(name):
    quality = mesh_info(read_mesh(DATA / name))["quality"]
    assert quality["inverted_cells"] == 0
    assert quality["mixed_orientation"] > 0
    assert quality["scaled_jacobian"]["min"] > 0
    result = invoke("info", DATA / name)
    assert result.exit_code == 0
    assert "numbered in both orientations" in result.stdout


@pytest.mark.parametrize("name", ["tetraMesh.vtk", "skfem_ex28.msh"])
def test_a_node_moved_across_its_opposite_facet_is_refused(tmp_path, name):
    selection = select_cells(read_mesh(DATA / name))
    points, cells = selection.points.copy(), selection.cells
    check_input_cells(points, cells)  # as published: accepted
    # an interior cell: none of its nodes on the boundary
    facets = np.sort(np.concatenate([np.delete(cells, i, axis=1) for i in range(cells.shape[1])]),
                     axis=1)
    unique, counts = np.unique(facets, axis=0, return_counts=True)
    boundary = np.isin(np.arange(len(points)), unique[counts == 1])
    cell = int(np.flatnonzero(~boundary[cells].any(axis=1))[0])
    node, facet = cells[cell, 0], cells[cell, 1:]
    centre = points[facet].mean(axis=0)
    points[node] = centre + 0.3 * (centre - points[node])
    assert folded_cells(points, cells).any()
    with pytest.raises(MeshError, match=r"mesh has \d+ inverted cells? \(first: cell \d+\)"):
        check_input_cells(points, cells)
    given = tmp_path / "tangled.vtu"
    kind = "tetra" if cells.shape[1] == 4 else "triangle"
    full = points if points.shape[1] == 3 else np.column_stack([points, np.zeros(len(points))])
    meshio.write(given, meshio.Mesh(full, [(kind, cells)]))
    result = invoke("optimize", given, tmp_path / "out.vtu", "-q")
    assert result.exit_code == 4
    assert "inverted cell" in result.stderr
    assert not (tmp_path / "out.vtu").exists()


def test_quad_mesh_with_boundary_lines_is_refused_not_tracked_as_its_lines(tmp_path):
    """SU2 cantilever: 1000 quads and boundary lines; the lines must not be optimized."""
    out = tmp_path / "out.vtu"
    result = invoke("optimize", DATA / "cantilever.su2", out, "-q")
    assert result.exit_code == 4
    assert result.stderr.count("\n") == 1
    assert "2D cells include quad (1000), which are not linear simplices" in result.stderr
    assert not out.exists()
    with pytest.raises(MeshError, match="quad"):
        select_cells(read_mesh(DATA / "cantilever.su2"), surface="1")


def test_polygon_surface_is_refused(tmp_path):
    result = invoke("optimize", DATA / "shark.ply", tmp_path / "out.vtu", "-q")
    assert result.exit_code == 4
    assert "quad" in result.stderr and "polygon" in result.stderr
    assert "not linear simplices" in result.stderr


def test_tetrahedra_with_a_hexahedron_are_refused(tmp_path):
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1],
                       [0, 1, 1], [1, 1, 1], [2, 0, 0]], float)
    mesh = meshio.Mesh(points, [("hexahedron", np.array([[0, 1, 4, 2, 3, 5, 7, 6]])),
                                ("tetra", np.array([[1, 8, 4, 5]])),
                                ("triangle", np.array([[1, 8, 4]]))])
    given = tmp_path / "mixed.vtu"
    meshio.write(given, mesh)
    with pytest.raises(MeshError, match=r"3D cells include hexahedron \(1\)"):
        select_cells(read_mesh(given))
