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


def test_gauss_newton_runs_on_both_backends():
    assert Options(backend="petsc", method="gauss-newton").method_for(4, 100, 3) == (
        "gauss-newton")


def test_last_iterate_writes_the_last_record_once():
    """Rank 0's signal handler under --backend petsc (``LastIterate.interrupt``): nothing
    to write before the first record; then the last recorded iterate, at once, and
    Interrupted; a second signal writes nothing; once the run writes OUT itself, a
    signal only asks it to stop."""
    from types import SimpleNamespace

    from preshape_cli.errors import Interrupted
    from preshape_cli.parallel.runner import LastIterate

    written = []
    last = LastIterate()
    record = last.recorder(lambda r: "stop?", written.append)
    last.interrupt()
    assert written == []
    assert [record(SimpleNamespace(points=p)) for p in ("X0", "X1")] == ["stop?"] * 2
    with pytest.raises(Interrupted):
        last.interrupt()
    last.interrupt()
    assert written == ["X1"]
    done = LastIterate()
    done.recorder(lambda r: False, written.append)(SimpleNamespace(points="X2"))
    done.release()
    done.interrupt()
    assert written == ["X1"]


def test_signal_while_a_record_is_written_waits_for_its_end():
    """A signal while rank 0 writes a record (log line, series frame) writes OUT at the
    record's end, from that record's iterate: OUT is always the log's last record."""
    import os
    import signal
    from types import SimpleNamespace

    from preshape_cli.cli.common import stop_on_signals
    from preshape_cli.errors import Interrupted
    from preshape_cli.parallel.runner import LastIterate

    log, written = [], []

    def recording(record):
        os.kill(os.getpid(), signal.SIGINT)  # its handler runs here, mid-record
        log.append(record.points)
        return False

    last = LastIterate()
    with stop_on_signals(last) as flag:
        record = last.recorder(recording, written.append)
        with pytest.raises(Interrupted):
            record(SimpleNamespace(points="X0"))
    assert flag["stop"] and log == written == ["X0"]
