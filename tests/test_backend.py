"""``--backend`` and ``--parallel-output`` on the serial path (no MPI needed)."""

from __future__ import annotations

import importlib.util

import pytest
from click.testing import CliRunner

from preshape_cli.cli import main
from preshape_cli.errors import OptionError
from preshape_cli.options import Options

NO_PETSC = importlib.util.find_spec("petsc4py") is None


@pytest.mark.skipif(not NO_PETSC, reason="petsc4py is installed here")
def test_petsc_backend_without_petsc4py_is_one_line_exit_2(tmp_path):
    result = CliRunner().invoke(main, ["optimize", "sample_meshes/cube.msh",
                                       str(tmp_path / "o.vtu"), "--backend", "petsc"])
    assert result.exit_code == 2
    lines = result.output.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("preshape: error: --backend petsc needs petsc4py and mpi4py")
    assert "make mpi" in lines[0]


def test_parallel_output_needs_petsc_backend(tmp_path):
    result = CliRunner().invoke(main, ["optimize", "sample_meshes/cube.msh",
                                       str(tmp_path / "o.pvtu"), "--parallel-output"])
    assert result.exit_code == 2
    assert "--parallel-output needs --backend petsc" in result.output


def test_backend_and_flags_are_validated():
    assert Options().backend == "serial" and Options().parallel_output is False
    with pytest.raises(OptionError, match="backend"):
        Options(backend="mpi")
    with pytest.raises(OptionError, match="parallel_output"):
        Options(parallel_output="yes")
    with pytest.raises(OptionError, match="linear_rtol"):
        Options(linear_rtol=0.0)


def test_gauss_newton_is_serial_only():
    with pytest.raises(OptionError, match="--method gauss-newton runs in one process only"):
        Options(backend="petsc", method="gauss-newton")
