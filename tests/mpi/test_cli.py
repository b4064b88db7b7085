"""``mpiexec -n 2 preshape optimize ... --backend petsc`` end to end: exit codes, the
one error line, SIGINT, --parallel-output. Runs without mpiexec (it starts mpiexec
itself); ``make test-mpi`` runs it once."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

UNDER_MPI = "OMPI_COMM_WORLD_SIZE" in os.environ or "PMI_RANK" in os.environ
pytestmark = pytest.mark.skipif(UNDER_MPI, reason="starts mpiexec itself")

PRESHAPE = [sys.executable, "-m", "preshape_cli"]
MPIEXEC = ["mpiexec", "-q", "--allow-run-as-root", "--oversubscribe", "-n", "2"]


def mpirun(*args: str, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([*MPIEXEC, *PRESHAPE, "optimize", *args, "--backend", "petsc"],
                          capture_output=True, text=True, timeout=600, **kw)


@pytest.mark.parametrize("args, code", [
    (("missing.msh", "OUT.vtu"), 3),
    (("sample_meshes/cube.msh", "OUT.vtu", "--target", "1+"), 5),
    (("sample_meshes/cube.msh", "OUT.vtu", "--max-iter", "1"), 6),
    (("sample_meshes/cube.msh", "OUT.vtu", "--solver", "direct"), 2),
])
def test_exit_codes_and_one_error_line(args, code, tmp_path):
    args = [a.replace("OUT", str(tmp_path / "out")) for a in args]
    serial = subprocess.run([*PRESHAPE, "optimize", *args, "-q"], capture_output=True,
                            text=True)
    run = mpirun(*args, "-q")
    assert run.returncode == code
    if code != 2:  # --solver direct is the PETSc backend's own refusal
        assert serial.returncode == code
    lines = run.stderr.splitlines()
    assert len(lines) == (0 if code == 6 else 1), run.stderr
    if code != 6:
        assert lines[0].startswith("preshape: error: ")


def test_sigint_writes_last_accepted_iterate(tmp_path):
    out, log = tmp_path / "int.vtu", tmp_path / "int.jsonl"
    proc = subprocess.Popen([*MPIEXEC, *PRESHAPE, "optimize", "sample_meshes/cube.msh",
                             str(out), "--backend", "petsc", "--linear-rtol", "1e-12",
                             "--ftol", "0", "--gtol", "0", "--max-iter", "100000",
                             "--log", str(log), "-q"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while (not log.exists() or len(log.read_text().splitlines()) < 3) \
            and time.monotonic() < deadline:
        time.sleep(0.5)
    ranks = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                           text=True).stdout.split()
    for pid in ranks:  # the ranks (mpiexec itself would kill them after 1 s)
        os.kill(int(pid), signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130
    assert "interrupted, wrote the last accepted iterate" in err
    assert out.exists()
    last = json.loads(log.read_text().splitlines()[-1])
    assert last["inverted_cells"] == 0


def test_parallel_output_pieces(tmp_path):
    out = tmp_path / "cube.pvtu"
    run = mpirun("sample_meshes/cube.msh", str(out), "--parallel-output", "--max-iter", "2",
                 "-q", "--json")
    assert run.returncode == 6, run.stderr
    assert json.loads(run.stdout)["ranks"] == 2
    text = out.read_text()
    for rank in (0, 1):
        assert (tmp_path / f"cube_{rank}.vtu").exists()
        assert f'Source="cube_{rank}.vtu"' in text
    assert 'Name="density_ratio"' in text and 'Name="displacement"' in text


def test_parallel_output_needs_pvtu(tmp_path):
    run = mpirun("sample_meshes/cube.msh", str(tmp_path / "x.vtu"), "--parallel-output")
    assert run.returncode == 8
    assert run.stderr.splitlines() == [
        f"preshape: error: {tmp_path / 'x.vtu'}: --parallel-output writes a .pvtu (one .vtu"
        " piece per rank), give OUT ending in .pvtu"]


def test_one_json_line_from_rank_0(tmp_path):
    run = mpirun("sample_meshes/cube.msh", str(tmp_path / "c.vtu"), "--max-iter", "2",
                 "--json", "-q")
    assert len(run.stdout.splitlines()) == 1
    assert Path(tmp_path / "c.vtu").exists()


def test_series_msh_is_one_gmsh_file(tmp_path):
    """--series FILE.msh under --backend petsc is the serial one gmsh file with
    multi-step views (not a folder named FILE.msh)."""
    series = tmp_path / "steps.msh"
    run = mpirun("sample_meshes/cube.msh", str(tmp_path / "c.vtu"), "--max-iter", "2",
                 "--series", str(series), "-q")
    assert run.returncode == 6, run.stderr
    assert series.is_file()
    assert series.read_text().count("$NodeData") >= 3  # iterates 0, 1, 2
