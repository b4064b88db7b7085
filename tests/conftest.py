"""Shared fixtures.

--- fixtures of test_objective / test_optimize / test_cli / test_readme (keep at top) ---
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_DIR = ROOT / "sample_meshes"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository root (holds README.md and sample_meshes/)."""
    return ROOT


@pytest.fixture(scope="session")
def sample_dir() -> Path:
    return SAMPLE_DIR


@pytest.fixture(scope="session")
def distorted_square() -> Path:
    return SAMPLE_DIR / "distorted_square.msh"


@pytest.fixture(scope="session")
def square() -> Path:
    return SAMPLE_DIR / "square.msh"


@pytest.fixture(scope="session")
def cube() -> Path:
    return SAMPLE_DIR / "cube.msh"


@pytest.fixture
def example_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temporary working directory with ``sample_meshes`` linked in and an empty ``out/``."""
    (tmp_path / "sample_meshes").symlink_to(SAMPLE_DIR, target_is_directory=True)
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    assert os.getcwd() == str(tmp_path)
    return tmp_path


# --- end of the fixtures above; other fixtures below ---
