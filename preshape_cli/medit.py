"""Medit ``.mesh`` features that meshio skips: corners, required entities, ridges.

mmg marks what must survive remeshing in these sections; preshape keeps those nodes
where they are (:mod:`preshape_cli.regions`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, MeshError


@dataclass
class MeditFeatures:
    """What a Medit ``.mesh`` file marks beyond its cells (0-based node indices).

    corners : (C,) nodes of the ``Corners`` section.
    required_vertices : (Q,) nodes of ``RequiredVertices``.
    ridges : (R, 2) node pairs of the ``Edges`` listed in ``Ridges``.
    required_edges : (S, 2) node pairs of the ``Edges`` listed in ``RequiredEdges``.
    """

    corners: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    required_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    ridges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    required_edges: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))

    def fixed_nodes(self) -> np.ndarray:
        """Sorted nodes (K,) that must stay: corners, required vertices and the nodes of
        required edges (ridges are feature lines: their nodes slide along them in 3D)."""
        parts = [self.corners, self.required_vertices, self.required_edges.ravel()]
        return np.unique(np.concatenate(parts)).astype(np.int64)


def read_medit_features(path: str | Path) -> MeditFeatures:
    """``Corners``, ``RequiredVertices``, ``Ridges`` and ``RequiredEdges`` of an ASCII
    Medit ``.mesh`` file (indices are 1-based in the file, 0-based here).

    Only these sections (and ``Edges``, which ``Ridges`` and ``RequiredEdges`` index:
    ``a b ref`` per edge) are parsed: each keyword is found as a whole word outside
    ``#`` comments, followed by its entry count and the entries, read with one bounded
    split each. Binary ``.meshb`` files and files without these sections give empty
    features.
    """
    path = Path(path)
    if path.suffix.lower() != ".mesh":
        return MeditFeatures()
    try:
        text = path.read_text(errors="replace")
    except OSError as error:
        raise InputError(f"{path}: cannot be read ({error.strerror}), check its permissions"
                         ) from None
    if "#" in text:
        text = re.sub(r"#[^\n]*", " ", text)
    names = ("Edges", "Corners", "RequiredVertices", "Ridges", "RequiredEdges")
    found = {match.group(1): match.end() for match in re.finditer(
        r"(?<![A-Za-z])(" + "|".join(names) + r")(?![A-Za-z])", text)}

    def section(name: str, width: int) -> np.ndarray:
        """The (count, width) integer entries after keyword ``name`` (empty if absent)."""
        if name not in found:
            return np.zeros((0, width), dtype=np.int64)
        head = text[found[name]:].split(maxsplit=1)
        try:
            count = int(head[0])
            entries = head[1].split(maxsplit=count * width)[:count * width] if count else []
            values = np.array(entries, dtype=float).astype(np.int64)
        except (IndexError, ValueError):
            raise MeshError(f"{path}: the {name} section is malformed, check the file"
                            ) from None
        if len(values) != count * width:
            raise MeshError(f"{path}: the {name} section has {len(values) // width} of its"
                            f" {count} entries, the file is truncated")
        return values.reshape(count, width)

    def edge_rows(name: str) -> np.ndarray:
        index = section(name, 1).ravel() - 1
        if not len(index):
            return np.zeros((0, 2), dtype=np.int64)
        edges = section("Edges", 3)[:, :2] - 1
        if index.min() < 0 or index.max() >= len(edges):
            raise MeshError(f"{path}: {name} refers to edges outside 1..{len(edges)},"
                            " the file is corrupt")
        return edges[index]

    return MeditFeatures(corners=section("Corners", 1).ravel() - 1,
                         required_vertices=section("RequiredVertices", 1).ravel() - 1,
                         ridges=edge_rows("Ridges"), required_edges=edge_rows("RequiredEdges"))
