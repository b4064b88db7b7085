"""Helpers shared by several test files (import as ``from helpers import ...``)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from preshape_cli.mesh_io import read_mesh, select_cells

SAMPLES = Path(__file__).resolve().parent.parent / "sample_meshes"


@functools.cache
def sample_mesh(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Read-only points (N, d) and tracked cells of ``sample_meshes/<name>``."""
    selection = select_cells(read_mesh(SAMPLES / name))
    points, cells = selection.points, selection.cells
    points.setflags(write=False)
    cells.setflags(write=False)
    return points, cells
