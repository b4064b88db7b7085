"""docs/CLI.md is what docs/cli_reference.py renders from the current --help texts."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_generator():
    path = ROOT / "docs" / "cli_reference.py"
    spec = importlib.util.spec_from_file_location("cli_reference", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_cli_reference_is_current():
    generator = load_generator()
    rendered = generator.render()
    committed = (ROOT / "docs" / "CLI.md").read_text()
    assert rendered == committed, "docs/CLI.md is stale: run python docs/cli_reference.py"


def test_cli_reference_covers_every_command():
    from preshape_cli.cli import main

    text = (ROOT / "docs" / "CLI.md").read_text()
    for name in main.commands:
        assert f"## preshape {name}\n" in text, name
        assert f"Usage: preshape {name} " in text, name
    assert "--series DIR" in text and "--out-dir DIR" in text


def test_readme_links_the_reference():
    assert "(docs/CLI.md)" in (ROOT / "README.md").read_text()
