"""The cases of the comparison: input meshes (points (N, d), simplices (M, d+1)) and
target densities q."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .judge import read_simplices

ROOT = Path(__file__).resolve().parent.parent
GRADED = "2+cos(5*2*pi*((x-0.35)**2+2*(y-0.4)**2))"


@dataclass
class Case:
    """A named input mesh and target; ``source`` says where the mesh comes from."""

    name: str
    source: str
    target: str
    points: np.ndarray
    cells: np.ndarray

    @property
    def dim(self) -> int:
        return self.points.shape[1]


def referenced_only(points: np.ndarray, cells: np.ndarray):
    """Drop the nodes no cell uses: points (N', d) and cells renumbered 0..N'-1."""
    used, inverse = np.unique(cells, return_inverse=True)
    return points[used], inverse.reshape(cells.shape)


def disk_with_hole(h: float = 0.04):
    """gmsh (OpenCASCADE) mesh of the disk of radius 1 with a hole of radius 0.3 at
    (0.35, 0.05), mesh size h: points (N, 2), triangles (M, 3)."""
    import gmsh

    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Verbosity", 1)
        gmsh.model.add("disk")
        outer = gmsh.model.occ.addDisk(0, 0, 0, 1, 1)
        hole = gmsh.model.occ.addDisk(0.35, 0.05, 0, 0.3, 0.3)
        gmsh.model.occ.cut([(2, outer)], [(2, hole)])
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMin", h)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.Algorithm", 6)
        gmsh.model.mesh.generate(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, element_nodes = gmsh.model.mesh.getElementsByType(2)
    finally:
        gmsh.finalize()
    index = np.zeros(int(tags.max()) + 1, np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    points = coords.reshape(-1, 3)[:, :2]
    cells = index[element_nodes.astype(np.int64)].reshape(-1, 3)
    return referenced_only(points, cells)


def from_file(path: Path):
    """Top-dimensional simplices of a mesh file, unreferenced nodes dropped."""
    return referenced_only(*read_simplices(path))


def all_cases() -> list[Case]:
    """The five cases, in the order of docs/COMPARE.md."""
    square = ROOT / "sample_meshes" / "distorted_square.msh"
    return [
        Case("square, uniform", "sample_meshes/distorted_square.msh", "1", *from_file(square)),
        Case("square, graded", "sample_meshes/distorted_square.msh", GRADED,
             *from_file(square)),
        Case("disk with a hole", "gmsh: disk r = 1, hole r = 0.3 at (0.35, 0.05), h = 0.04",
             "2+cos(2*pi*(x**2+y**2))", *disk_with_hole()),
        Case("annulus (scikit-fem)", "tests/data/skfem_annulus.msh",
             "1+3*exp(-20*(x**2+y**2))", *from_file(ROOT / "tests" / "data" / "skfem_annulus.msh")),
        Case("cube", "sample_meshes/cube.msh", "1+0.8*sin(2*pi*x)*sin(pi*y)",
             *from_file(ROOT / "sample_meshes" / "cube.msh")),
    ]
