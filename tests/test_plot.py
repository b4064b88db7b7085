"""Tests of preshape plot (off-screen, no display) and of the README's inspection examples."""

from __future__ import annotations

import re
import shlex
import struct
from pathlib import Path

import numpy as np
import pytest

from preshape_cli.errors import EXIT_INPUT, EXIT_OUTPUT, EXIT_USAGE, InputError
from preshape_cli.mesh_io import read_mesh
from preshape_cli.plotting import plot_mesh

pytest.importorskip("pyvista")

from helpers import ROOT, SAMPLES
from helpers import invoke as run


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()[:24]
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def distinct_colours(path: Path) -> int:
    import pyvista as pv

    image = pv.read(path)
    pixels = np.asarray(image.point_data.active_scalars)
    return len(np.unique(pixels.reshape(len(pixels), -1), axis=0))


def assert_image(path: Path, size=(200, 150)) -> None:
    assert path.is_file()
    assert png_size(path) == size
    assert distinct_colours(path) > 10
    assert not list(path.parent.glob(f".{path.name}.preshape-*"))  # no temporary left


@pytest.fixture(scope="module")
def optimized(tmp_path_factory):
    """A 3-iteration optimize run: its output mesh and its log."""
    folder = tmp_path_factory.mktemp("run")
    out, log = folder / "out.vtu", folder / "log.jsonl"
    result = run("optimize", SAMPLES / "distorted_square.msh", out, "--max-iter", 3,
                 "--log", log, "-q")
    assert result.exit_code in (0, 6), result.output
    return out, log


def test_plot_square(tmp_path):
    out = tmp_path / "square.png"
    result = run("plot", SAMPLES / "square.msh", out, "--size", 200, 150)
    assert result.exit_code == 0, result.output
    assert_image(out)


def test_plot_cube_without_edges(tmp_path):
    out = tmp_path / "cube.png"
    result = run("plot", SAMPLES / "cube.msh", out, "--size", 200, 150, "--no-edges")
    assert result.exit_code == 0, result.output
    assert_image(out)


def test_plot_surface_and_field(tmp_path, optimized):
    out = tmp_path / "sphere.png"
    assert plot_mesh(read_mesh(SAMPLES / "sphere_surface.stl"), out, size=(200, 150)) is None
    assert_image(out)
    mesh, _ = optimized
    out = tmp_path / "ratio.png"
    assert plot_mesh(read_mesh(mesh), out, size=(200, 150)) == "density_ratio"
    assert_image(out)
    out = tmp_path / "displacement.png"
    result = run("plot", mesh, out, "--field", "displacement", "--size", 200, 150)
    assert result.exit_code == 0, result.output
    assert_image(out)


def test_plot_log(tmp_path, optimized):
    _, log = optimized
    out = tmp_path / "log.png"
    result = run("plot", "--log", log, out, "--size", 200, 150)
    assert result.exit_code == 0, result.output
    assert_image(out)


def test_plot_unknown_field(tmp_path, optimized):
    mesh, _ = optimized
    result = run("plot", mesh, tmp_path / "x.png", "--field", "nope")
    assert result.exit_code == EXIT_INPUT
    assert re.match(r"preshape: error: field 'nope' does not exist \(fields: .*density_ratio",
                    result.stderr)
    assert not (tmp_path / "x.png").exists()
    with pytest.raises(InputError):
        plot_mesh(read_mesh(mesh), tmp_path / "x.png", field="nope")


def test_plot_usage_and_output_errors(tmp_path, optimized):
    mesh, log = optimized
    assert run("plot", mesh).exit_code == EXIT_USAGE
    assert run("plot", "--log", log, mesh, tmp_path / "a.png").exit_code == EXIT_USAGE
    assert run("plot", "--log", log, tmp_path / "a.png", "--field", "g").exit_code == EXIT_USAGE
    assert run("plot", mesh, tmp_path / "a.png", "--size", 0, 10).exit_code == EXIT_USAGE
    result = run("plot", mesh, tmp_path / "a.txt")
    assert result.exit_code == EXIT_OUTPUT and "unknown image format" in result.stderr
    result = run("plot", mesh, tmp_path / "missing" / "a.png")
    assert result.exit_code == EXIT_OUTPUT and "does not exist" in result.stderr
    result = run("plot", "--log", tmp_path / "nope.jsonl", tmp_path / "a.png")
    assert result.exit_code == EXIT_INPUT and "no such log file" in result.stderr
    bad = tmp_path / "bad.jsonl"
    bad.write_text("not json\n")
    result = run("plot", "--log", bad, tmp_path / "a.png")
    assert result.exit_code == EXIT_INPUT and "not a readable preshape log" in result.stderr


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Inspecting meshes: info, quality, plot, sample", 1)[1]
    section = section.split("\n## ", 1)[0]
    blocks = re.findall(r"```\n(.*?)```", section, re.S)
    return [line for block in blocks for line in block.splitlines()
            if line.startswith("preshape ")]


def test_readme_inspection_examples_run(tmp_path, monkeypatch):
    """Every command line of the README section runs, with the exit code it states."""
    commands = _readme_commands()
    assert {shlex.split(c)[1] for c in commands} >= {"info", "quality", "plot", "sample"}
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sample_meshes").symlink_to(SAMPLES)
    (tmp_path / "out").mkdir()
    for command in commands:
        stated = re.search(r"#\s*exits (\d+)", command)
        expected = {int(stated.group(1))} if stated else {0}
        args = shlex.split(command, comments=True)[1:]
        result = run(*args)
        assert result.exit_code in expected, (command, result.output)
    assert png_size(tmp_path / "out" / "run.png") == (800, 600)
    assert (tmp_path / "out" / "run-log.png").is_file()
