"""The cases of the repair comparison (docs/COMPARE.md, "Repair"): folded meshes and
meshes with slivers, as points (N, d) and simplices (M, k+1).

Folded families are built deterministically from the sample meshes, with the recipe
of tests/test_repair.py (``shaken_points``, ``folded_input``), copied here because
compare/ does not import tests/: interior nodes moved by uniform random vectors in
[-a h, a h]^d (numpy's default_rng, seed 1), h the node size; or the unit square's
boundary pushed down by 30 % (y -> 0.7 y on the boundary nodes) with the interior
nodes left in place. The cells are numbered so that every cell of the clean mesh has
a positive signed volume (TMOP measures det J against the reference element, so a
folded cell is one with det J < 0).

Sliver cases: gmsh t13's remeshed surface and its STL data (standalone surfaces,
triangles in 3D) and the scikit-fem tetrahedral meshes of tests/data with the
smallest dihedral angles (skfem_cuubat.msh 14.4 degrees, skfem_box.msh 17.4; the
other tetrahedral meshes there, tetraMesh.vtk 41.7, are better; skfem_ex28.msh is
a triangle mesh).
"""

from __future__ import annotations

from dataclasses import dataclass

import meshio
import numpy as np

from .cases import ROOT, from_file, referenced_only
from .judge import boundary_facets, signed_volumes


@dataclass
class RepairCase:
    """A named input mesh for ``preshape repair``; ``source`` says how it was made.

    ``points`` (N, d), ``cells`` (M, k+1): k = d for planar and volume meshes, k = 2
    with d = 3 for a standalone surface.
    """

    name: str
    source: str
    points: np.ndarray
    cells: np.ndarray

    @property
    def surface(self) -> bool:
        """True for a standalone surface (triangles in 3D)."""
        return self.cells.shape[1] == 3 and self.points.shape[1] == 3

    @property
    def kind(self) -> str:
        """'triangles', 'tetrahedra' or 'surface triangles'."""
        if self.surface:
            return "surface triangles"
        return "triangles" if self.cells.shape[1] == 3 else "tetrahedra"


def positively_numbered(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """cells (M, d+1) with two nodes swapped where the signed volume is negative."""
    cells = cells.copy()
    negative = signed_volumes(points, cells) < 0
    cells[negative, :2] = cells[negative, 1::-1]
    return cells


def node_size(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Local cell size h (N,) at the nodes: (mean of |C| over the node's cells)^(1/k)."""
    n, k1 = len(points), cells.shape[1]
    volumes = np.abs(signed_volumes(points, cells))
    sums = np.bincount(cells.ravel(), weights=np.repeat(volumes, k1), minlength=n)
    counts = np.bincount(cells.ravel(), minlength=n)
    mean = np.divide(sums, counts, out=np.zeros(n), where=counts > 0)
    return mean ** (1.0 / (k1 - 1))


def boundary_nodes(n: int, cells: np.ndarray) -> np.ndarray:
    """Boolean (n,): the nodes on a facet of only one cell."""
    mask = np.zeros(n, bool)
    mask[np.unique(boundary_facets(cells))] = True
    return mask


def shaken_points(points: np.ndarray, cells: np.ndarray, amplitude: float,
                  seed: int = 1) -> np.ndarray:
    """Interior nodes moved by uniform random vectors in [-a h, a h]^d, h the node size
    (tests/test_repair.py's recipe)."""
    h = node_size(points, cells)
    move = np.random.default_rng(seed).uniform(-1, 1, points.shape) * amplitude * h[:, None]
    move[boundary_nodes(len(points), cells)] = 0.0
    return points + move


def pushed_points(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The boundary nodes' y scaled by 0.7 (the unit square's top edge pushed down by
    30 %), the interior nodes left in place."""
    moved = points.copy()
    moved[boundary_nodes(len(points), cells), 1] *= 0.7
    return moved


def surface_file(path) -> tuple[np.ndarray, np.ndarray]:
    """The triangles of a surface mesh file, points (N, 3), unreferenced nodes dropped."""
    mesh = meshio.read(path)
    triangles = np.concatenate([c.data for c in mesh.cells if c.type == "triangle"])
    return referenced_only(np.asarray(mesh.points[:, :3], float), triangles.astype(np.int64))


#: (sample, amplitude a, about which fraction of the cells folds); the square's
#: amplitudes are tests/test_repair.py's, the cube's are set for sample_meshes/cube.msh
#: (the tests use a coarser cube)
SHAKEN = [
    ("square", 0.87, "5 %"),
    ("square", 1.25, "20 %"),
    ("cube", 1.05, "5 %"),
    ("cube", 2.25, "20 %"),
]


def all_repair_cases() -> list[RepairCase]:
    """The folded and the sliver cases, in the order of docs/COMPARE.md."""
    cases = []
    for sample, amplitude, fraction in SHAKEN:
        points, cells = from_file(ROOT / "sample_meshes" / f"{sample}.msh")
        cells = positively_numbered(points, cells)
        cases.append(RepairCase(
            f"{sample}, {fraction} folded",
            f"sample_meshes/{sample}.msh, interior nodes shaken by a = {amplitude} "
            "of the node size (seed 1)", shaken_points(points, cells, amplitude), cells))
    points, cells = from_file(ROOT / "sample_meshes" / "square.msh")
    cells = positively_numbered(points, cells)
    cases.append(RepairCase(
        "square, top pushed down", "sample_meshes/square.msh, boundary nodes' y scaled "
        "by 0.7, interior nodes left in place", pushed_points(points, cells), cells))
    data = ROOT / "tests" / "data"
    for name, file in (("gmsh t13 remeshed", "gmsh_t13_remeshed.msh"),
                       ("gmsh t13 STL data", "gmsh_t13_data.stl")):
        cases.append(RepairCase(name, f"tests/data/{file} (standalone surface)",
                                *surface_file(data / file)))
    for name, file in (("scikit-fem cuubat", "skfem_cuubat.msh"),
                       ("scikit-fem box", "skfem_box.msh")):
        points, cells = from_file(data / file)
        cases.append(RepairCase(name, f"tests/data/{file} (tetrahedra, tags dropped)",
                                points, positively_numbered(points, cells)))
    return cases
