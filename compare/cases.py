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
        Case("disk with a hole", "gmsh: disk r = 1, hole r = 0.3 at (0.35, 0.05), h = 0.04"
             " (sample_meshes/disk_with_hole.msh)", "2+cos(2*pi*(x**2+y**2))",
             *from_file(ROOT / "sample_meshes" / "disk_with_hole.msh")),
        Case("annulus (scikit-fem)", "tests/data/skfem_annulus.msh",
             "1+3*exp(-20*(x**2+y**2))", *from_file(ROOT / "tests" / "data" / "skfem_annulus.msh")),
        Case("cube", "sample_meshes/cube.msh", "1+0.8*sin(2*pi*x)*sin(pi*y)",
             *from_file(ROOT / "sample_meshes" / "cube.msh")),
    ]
