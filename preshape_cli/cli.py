"""The ``preshape`` command line: the only module that imports click and rich.

Every :class:`~preshape_cli.errors.PreshapeError` becomes one line on stderr,
``preshape: error: <what>``, and its exit code; a traceback appears only with
``--debug``. stdout stays empty except for ``--json``.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import click

from . import __version__
from .errors import (
    EXIT_CONVERGENCE,
    EXIT_INTERRUPTED,
    EXIT_MAX_ITER,
    EXIT_OK,
    InputError,
    PreshapeError,
)
from .solvers import SOLVER_CHOICES

DEFAULTS = None  # filled lazily from optimize.Options to keep one source of truth

STOP_EXIT = {
    "gtol": EXIT_OK,
    "ftol": EXIT_OK,
    "stationary": EXIT_OK,
    "max_iter": EXIT_MAX_ITER,
    "line_search_failed": EXIT_CONVERGENCE,
    "interrupted": EXIT_INTERRUPTED,
}

STOP_TEXT = {
    "gtol": "converged: ||U|| fell below gtol times its first value",
    "ftol": "converged: relative decrease of J fell below ftol",
    "stationary": "converged: the input is already stationary (U = 0)",
    "max_iter": "stopped: iteration cap reached before a tolerance",
    "line_search_failed": "stopped: no admissible descent step found",
    "interrupted": "interrupted: stopped after the current iteration",
}


def fail(error: BaseException, debug: bool) -> None:
    """Print one error line (and the expression caret) and exit with its code."""
    if debug:
        import traceback

        traceback.print_exception(error)
    message = str(error)
    click.echo(f"preshape: error: {message}", err=True)
    caret = getattr(error, "caret", None)
    if callable(caret) and caret():
        click.echo(caret(), err=True)
    sys.exit(getattr(error, "exit_code", 1))


@contextmanager
def stop_on_signals():
    """While active, SIGINT/SIGTERM set a flag instead of killing the process."""
    flag = {"stop": False, "signal": None}

    def handler(signum, frame):
        flag["stop"] = True
        flag["signal"] = signal.Signals(signum).name

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


class Display:
    """Per-iteration output: a rich live table on a TTY, plain lines on a pipe, or none."""

    HEADER = f"{'iter':>5} {'J':>12} {'||U||':>11} {'step':>9} {'trials':>6} {'err_p99':>9}"

    def __init__(self, quiet: bool):
        self.quiet = quiet
        self.live = None
        self.tty = sys.stderr.isatty() and os.environ.get("NO_COLOR") is not None or (
            sys.stderr.isatty())
        self.lines = 0

    def line(self, r) -> str:
        return (f"{r.iteration:5d} {r.J:12.6e} {r.grad_norm:11.4e} {r.step:9.3g}"
                f" {r.line_search_trials:6d} {r.density_error_p99:9.4f}")

    def __enter__(self):
        if self.quiet:
            return self
        if sys.stderr.isatty():
            from rich.console import Console
            from rich.live import Live

            self.console = Console(stderr=True)
            self.live = Live("", console=self.console, transient=False, refresh_per_second=8)
            self.live.__enter__()
        else:
            click.echo(self.HEADER, err=True)
        return self

    def update(self, record) -> None:
        if self.quiet:
            return
        if self.live is not None:
            from rich.text import Text

            self.live.update(Text(self.HEADER + "\n" + self.line(record)))
        else:
            click.echo(self.line(record), err=True)

    def __exit__(self, *exc):
        if self.live is not None:
            self.live.__exit__(*exc)


def _options_defaults():
    from .optimize import Options

    return Options()


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="preshape")
def main() -> None:
    """preshape: move mesh nodes to a target density, keeping the shape (pre-shape calculus)."""


D = _options_defaults()


@main.command()
@click.argument("inputs", metavar="IN", type=click.Path(path_type=Path))
@click.argument("output", metavar="OUT", type=click.Path(path_type=Path))
@click.option("--target", metavar="EXPR",
              help="Target node density q(x, y, z), normalised on the mesh [default: 1].")
@click.option("--target-field", metavar="NAME", help="Use point field NAME of IN as q.")
@click.option("--alpha-le", type=click.FloatRange(min=0.0, min_open=True), default=D.alpha_le,
              show_default=True, help="Weight of the elasticity term of the metric.")
@click.option("--alpha-l2", type=click.FloatRange(min=0.0, min_open=True), default=D.alpha_l2,
              show_default=True, help="Weight of the L2 term of the metric.")
@click.option("--mu", type=click.FloatRange(min=0.0, min_open=True), default=D.mu,
              show_default=True, help="Lamé parameter of the metric (volume meshes).")
@click.option("--step", type=click.FloatRange(min=0.0, min_open=True), default=D.step,
              show_default=True, help="First trial step c of the line search.")
@click.option("--step-rule", type=click.Choice(["adaptive", "paper"]), default=D.step_rule,
              show_default=True,
              help="adaptive: next trial is twice the last step; paper: always start at c.")
@click.option("--method", type=click.Choice(["lbfgs", "gradient"]), default=D.method,
              show_default=True,
              help="gradient: the paper's descent along -U; lbfgs: quasi-Newton on top of it.")
@click.option("--gtol", type=click.FloatRange(min=0.0), default=D.gtol, show_default=True,
              help="Stop when ||U||_L2 <= gtol * ||U_0||_L2.")
@click.option("--ftol", type=click.FloatRange(min=0.0), default=D.ftol, show_default=True,
              help="Stop when J fell by <= ftol per iteration (relative, over the last 5).")
@click.option("--max-iter", type=click.IntRange(min=0), default=D.max_iter, show_default=True,
              help="Iteration cap (exit code 6 when reached).")
@click.option("--solver", type=click.Choice(SOLVER_CHOICES), default=D.solver,
              show_default=True, help="Linear solver for the metric system.")
@click.option("--log", "log_path", type=click.Path(path_type=Path), metavar="FILE",
              help="Per-iteration log, JSON Lines (.jsonl) or CSV (.csv).")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON summary on stdout.")
@click.option("-q", "--quiet", is_flag=True, help="No per-iteration output.")
@click.option("--in-place", is_flag=True, help="Allow OUT to be the same file as IN.")
@click.option("--debug", is_flag=True, help="Show tracebacks of errors.")
def optimize(inputs, output, target, target_field, alpha_le, alpha_l2, mu, step, step_rule,
             method, gtol, ftol, max_iter, solver, log_path, as_json, quiet, in_place, debug):
    """Relocate the nodes of IN to the target density and write OUT.

    Same cells, same order, same connectivity; boundary nodes stay where they are.
    OUT gets point data g, target, density, displacement and cell data
    density_ratio (1 is perfect) and radius_ratio.
    """
    try:
        summary, code = _optimize_one(
            inputs, output, target=target, target_field=target_field, quiet=quiet,
            in_place=in_place, log_path=log_path,
            options=dict(alpha_le=alpha_le, alpha_l2=alpha_l2, mu=mu, step=step,
                         step_rule=step_rule, method=method, gtol=gtol, ftol=ftol,
                         max_iter=max_iter, solver=solver))
    except PreshapeError as error:
        fail(error, debug)
    except MemoryError as error:
        fail(InputError(f"out of memory ({error}), use a smaller mesh"), debug)
    if as_json:
        click.echo(json.dumps(summary))
    sys.exit(code)


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _optimize_one(inputs: Path, output: Path, *, target, target_field, quiet, in_place,
                  log_path, options) -> tuple[dict, int]:
    from .api import optimize as api_optimize
    from .api import write_result
    from .mesh_io import read_mesh
    from .optimize import LOG_FIELDS, StopReason
    from .records import LogWriter

    start = time.perf_counter()
    if (_same_file(inputs, output) or inputs.resolve() == output.resolve()) and not in_place:
        raise InputError(f"{output}: OUT is the same file as IN, give another OUT"
                         " or pass --in-place")
    mesh = read_mesh(inputs)
    log = LogWriter(log_path, LOG_FIELDS) if log_path is not None else None
    display = Display(quiet)
    try:
        with stop_on_signals() as flag, display:
            def callback(record):
                if log is not None:
                    log.write(record.as_dict())
                display.update(record)
                return flag["stop"]

            result = api_optimize(mesh, target=target, target_field=target_field,
                                  callback=callback, **options)
    finally:
        if log is not None:
            log.close()
    write_result(output, result)
    fields = result.cell_fields()
    import numpy as np

    ratio = fields["density_ratio"]
    quality = fields["radius_ratio"]
    summary = {
        "input": str(inputs),
        "output": str(output),
        "nodes": int(len(result.points)),
        "cells": int(len(result.problem.tracked_cells)),
        "iterations": result.iterations,
        "stop_reason": result.stop_reason,
        "converged": result.converged,
        "J0": result.J0,
        "J": result.J,
        "density_ratio_p01": float(np.percentile(ratio, 1)),
        "density_ratio_p50": float(np.percentile(ratio, 50)),
        "density_ratio_p99": float(np.percentile(ratio, 99)),
        "min_quality_before": result.history[0].min_quality,
        "min_quality_after": float(quality.min()),
        "inverted_cells": result.history[-1].inverted_cells,
        "seconds": time.perf_counter() - start,
    }
    if not quiet:
        click.echo(f"{STOP_TEXT[result.stop_reason]} after {result.iterations} iterations,"
                   f" J {result.J0:.4e} -> {result.J:.4e}; wrote {output}", err=True)
    if result.stop_reason == StopReason.INTERRUPTED:
        click.echo("preshape: interrupted, wrote the last accepted iterate", err=True)
    return summary, STOP_EXIT[result.stop_reason]


if __name__ == "__main__":
    main()
