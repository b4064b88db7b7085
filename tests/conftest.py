"""Shared fixtures (shared constants and helpers are in helpers.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from helpers import SAMPLES


@pytest.fixture
def example_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temporary working directory with ``sample_meshes`` linked in and an empty ``out/``."""
    (tmp_path / "sample_meshes").symlink_to(SAMPLES, target_is_directory=True)
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    assert os.getcwd() == str(tmp_path)
    return tmp_path
