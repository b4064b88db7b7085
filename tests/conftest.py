"""Shared fixtures (shared constants and helpers are in helpers.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from helpers import SAMPLES

try:  # not in .venv-mpi, whose tests (tests/mpi) draw no examples
    from hypothesis import settings
except ImportError:
    settings = None
if settings is not None:
    # make test draws the same property and fuzz examples every run (a CI run is
    # reproducible and takes the same time); make fuzz (HYPOTHESIS_PROFILE=fuzz) explores.
    settings.register_profile("default", max_examples=200, derandomize=True)
    settings.register_profile("fuzz", max_examples=2500)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture
def example_cwd(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temporary working directory with ``sample_meshes`` linked in and an empty ``out/``."""
    (tmp_path / "sample_meshes").symlink_to(SAMPLES, target_is_directory=True)
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path)
    assert os.getcwd() == str(tmp_path)
    return tmp_path
