"""README.md stays true: its examples run, its exit-code table is the code's."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
from click.testing import CliRunner

from preshape_cli.cli import main
from preshape_cli.errors import EXIT_CODES

README = Path(__file__).resolve().parents[1] / "README.md"


def between(text: str, name: str) -> str:
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    assert text.count(start) == 1 and text.count(end) == 1, name
    return text.split(start, 1)[1].split(end, 1)[0]


def example_commands() -> list[str]:
    block = between(README.read_text(), "examples")
    return [line.strip() for line in block.splitlines() if line.strip().startswith("preshape ")]


COMMANDS = example_commands()


def test_readme_has_examples():
    assert len(COMMANDS) >= 4


@pytest.mark.parametrize("command", COMMANDS)
def test_example_runs(command, example_cwd):
    args = shlex.split(command)
    assert args[0] == "preshape"
    result = CliRunner().invoke(main, args[1:])
    assert "Traceback" not in result.stderr
    assert result.exit_code == 0, (command, result.stderr, repr(result.exception))
    out = next(a for a in args[2:] if a.startswith("out/"))
    assert (example_cwd / out).is_file()
    if "--log" in args:
        assert (example_cwd / args[args.index("--log") + 1]).is_file()


def test_exit_code_table_matches_errors():
    block = between(README.read_text(), "exit-codes")
    rows = []
    for line in block.splitlines():
        match = re.fullmatch(r"\|\s*(\d+)\s*\|\s*(.*?)\s*\|", line.strip())
        if match:
            rows.append((int(match.group(1)), match.group(2)))
    assert rows == list(EXIT_CODES.items())


def python_api_snippet() -> str:
    text = README.read_text()
    section = text.split("## Python API", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, flags=re.S)
    assert match, "no ```python block in the Python API section"
    return match.group(1)


def test_python_api_snippet_runs(example_cwd, capsys):
    code = python_api_snippet()
    exec(compile(code, "README.md:Python API", "exec"), {"__name__": "__readme__"})
    printed = capsys.readouterr().out.split()
    assert printed[0] in ("gtol", "ftol", "stationary")
    assert float(printed[3]) < float(printed[2])
    assert (example_cwd / "out" / "api.vtu").is_file()
