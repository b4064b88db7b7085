"""The ``preshape`` command line: with cli_display, cli_batch and cli_inspect, the only
modules that import click and rich.

Every :class:`~preshape_cli.errors.PreshapeError` becomes one line on stderr,
``preshape: error: <what>``, and its exit code; a traceback appears only with
``--debug``. stdout stays empty except for ``--json``. The options of the problem and
of the descent are generated from :mod:`preshape_cli.options`, where their defaults,
ranges and help texts are written once.
"""

from __future__ import annotations

import os

# The work is sparse and memory-bound: BLAS threads only contend (measured: a 12k-long
# dot product is 7x slower with threads on a loaded 2-core machine). Users can override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import json
import math
import signal
import sys
from contextlib import contextmanager
from dataclasses import fields
from functools import partial
from pathlib import Path
from typing import NoReturn

import click

from . import __version__
from .cli_display import Display, error_text, internal_error
from .errors import EXIT_INTERRUPTED, InputError, Interrupted, PreshapeError
from .options import Options, Problem, field_type, flag_name, split_keywords


def fail(error: BaseException, debug: bool) -> None:
    """Print the one error line and exit with its code."""
    if debug:
        import traceback

        traceback.print_exception(error)
    click.echo(error_text(error), err=True)
    sys.exit(getattr(error, "exit_code", 1))


@contextmanager
def stop_on_signals(last=None):
    """While active, SIGINT/SIGTERM set a flag instead of killing the process: the
    descent stops after the current iteration. With ``last`` (a ``--backend petsc``
    run's :class:`~preshape_cli.parallel.runner.LastIterate`) a signal on rank 0 also
    writes the last accepted iterate at once and raises
    :class:`~preshape_cli.errors.Interrupted`: mpiexec kills the ranks too soon after
    a signal to wait for the iteration's end."""
    flag = {"stop": False, "signal": None}

    def handler(signum, frame):
        flag["stop"] = True
        flag["signal"] = signal.Signals(signum).name
        if last is not None:
            last.interrupt()

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


class FiniteFloatRange(click.FloatRange):
    """click's FloatRange lets nan and inf through; this one does not."""

    def convert(self, value, param, ctx):
        value = super().convert(value, param, ctx)
        if not math.isfinite(value):
            self.fail(f"{value} is not a finite number.", param, ctx)
        return value


def click_type(spec):
    """The click parameter type of a :func:`~preshape_cli.options.option` field."""
    meta = spec.metadata
    if meta["choices"] is not None:
        return click.Choice(meta["choices"])
    if meta["path"]:
        return click.Path(path_type=Path)
    kind = field_type(spec)
    bounds = dict(min=meta["low"], max=meta["high"])
    if kind is int:
        return click.IntRange(**{k: None if v is None else int(v) for k, v in bounds.items()})
    if kind is float:
        return FiniteFloatRange(**bounds, min_open=meta["low_open"],
                                max_open=meta["high_open"])
    return None


def problem_options(names: tuple[str, ...] | None = None):
    """Decorator adding the click options of the :class:`Problem` and :class:`Options`
    fields (those in ``names`` only, if given), in the dataclasses' order."""
    specs = [s for cls in (Problem, Options) for s in fields(cls)
             if s.metadata["cli"] and (names is None or s.name in names)]

    def decorate(command):
        for spec in reversed(specs):
            meta = spec.metadata
            if field_type(spec) is bool:
                command = click.option(flag_name(spec.name), spec.name, is_flag=True,
                                       default=spec.default, help=meta["help"])(command)
                continue
            command = click.option(flag_name(spec.name), spec.name, type=click_type(spec),
                                   default=spec.default, show_default=meta["show_default"],
                                   metavar=meta["metavar"], help=meta["help"])(command)
        return command

    return decorate


class Guarded(click.Group):
    """Turns any error a command lets through into one line and an exit code."""

    def invoke(self, ctx):
        import warnings

        # Non-finite intermediate values are detected and reported by preshape itself.
        warnings.simplefilter("ignore", RuntimeWarning)
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.ClickException, click.Abort, SystemExit):
            raise
        except PreshapeError as error:
            fail(error, debug_requested())
        except MemoryError:
            fail(InputError("out of memory, use a smaller mesh or a machine with more memory"),
                 debug_requested())
        except Exception as error:
            if debug_requested():
                import traceback

                traceback.print_exception(error)
            fail(internal_error(error), False)


def debug_requested() -> bool:
    return "--debug" in sys.argv[1:] or bool(os.environ.get("PRESHAPE_DEBUG"))


@click.group(cls=Guarded, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="preshape")
def main() -> None:
    """preshape: move mesh nodes to a target density, keeping the shape (pre-shape calculus)."""



@main.command()
@click.argument("paths", nargs=-1, metavar="IN... [OUT]", type=click.Path(path_type=Path))
@problem_options()
@click.option("--log", "log_path", metavar="FILE",
              help="Per-iteration log, JSON Lines (.jsonl) or CSV (.csv). With --out-dir it"
                   " must contain {stem}, e.g. logs/{stem}.jsonl.")
@click.option("--series", "series_dir", metavar="DIR",
              help="Write the iterates with all fields to DIR/step_0000.vtu, ... and the"
                   " ParaView index DIR/series.pvd (timestep = iteration); a DIR ending in"
                   " .msh is one gmsh file instead, the fields as views with one time step"
                   " per iterate. With --out-dir it must contain {stem}.")
@click.option("--every", type=click.IntRange(min=1), metavar="K",
              help="With --series: write every K-th iterate, and the last [default: 1].")
@click.option("--out-dir", type=click.Path(path_type=Path, file_okay=False), metavar="DIR",
              help="Batch: every positional argument is an input; write DIR/<stem><suffix>"
                   " (DIR is created).")
@click.option("--suffix", metavar=".EXT",
              help="Batch: extension of the outputs in --out-dir [default: .vtu].")
@click.option("-j", "--jobs", type=click.IntRange(min=1), metavar="N",
              help="Batch: optimize N meshes at a time in separate processes [default: 1].")
@click.option("--json", "as_json", is_flag=True,
              help="Print a JSON summary on stdout (batch: one JSON line per mesh).")
@click.option("-q", "--quiet", is_flag=True, help="No per-iteration output.")
@click.option("-v", "--verbose", is_flag=True,
              help="Per-iteration lines also show min_quality and shape deviation.")
@click.option("--in-place", is_flag=True, help="Allow OUT to be the same file as IN.")
@click.option("--debug", is_flag=True, help="Show tracebacks of errors.")
def optimize(paths, log_path, series_dir, every, out_dir, suffix, jobs, as_json, quiet,
             verbose, in_place, debug, **values):
    """Relocate the nodes of IN to the target density and write OUT.

    Same cells, same order, same connectivity; boundary nodes stay on the boundary
    (with --boundary fixed: where they are).
    OUT gets point data g, target, density, displacement and cell data
    density_ratio (1 is perfect) and radius_ratio.

    Batch: preshape optimize A.msh B.msh ... --out-dir DIR [--jobs N] writes
    DIR/A.vtu, DIR/B.vtu, ... and one summary line per mesh on stdout; a mesh that
    fails does not stop the others. The exit code: 130 if interrupted, else the first
    error among the meshes (70, 3, 4, 5, 8), else 7, else 6, else 9, else 0.
    """
    ctx = click.get_current_context()
    if quiet and verbose:
        raise click.UsageError("-q/--quiet and -v/--verbose exclude each other", ctx=ctx)
    if every is not None and series_dir is None:
        raise click.UsageError("--every needs --series DIR", ctx=ctx)
    problem, options = split_keywords(values)
    if options.backend == "petsc":
        start_parallel(ctx, out_dir, jobs, debug)
    elif options.parallel_output:
        raise click.UsageError("--parallel-output needs --backend petsc", ctx=ctx)
    job = dict(problem=problem, options=options, in_place=in_place, every=every or 1)
    if out_dir is not None:
        from .cli_batch import optimize_batch

        sys.exit(optimize_batch(ctx, paths, out_dir, suffix or ".vtu", jobs or 1, job,
                                log_path=log_path, series_dir=series_dir, quiet=quiet,
                                as_json=as_json, debug=debug))
    if suffix is not None or jobs is not None:
        raise click.UsageError("--suffix and --jobs need --out-dir DIR (batch mode)", ctx=ctx)
    if len(paths) != 2:
        raise click.UsageError(
            "give IN and OUT, or several inputs with --out-dir DIR"
            f" (got {len(paths)} path{'' if len(paths) == 1 else 's'})", ctx=ctx)
    try:
        summary = optimize_one(paths[0], paths[1], quiet=quiet, verbose=verbose,
                               announce=True, log=log_path, series=series_dir, **job)
    except PreshapeError as error:
        fail(error, debug)
    except MemoryError as error:
        fail(InputError(f"out of memory ({error}), use a smaller mesh"), debug)
    if as_json:
        click.echo(json.dumps(summary.as_dict()))
    sys.exit(summary.exit_code)


def start_parallel(ctx, out_dir, jobs, debug: bool) -> None:
    """``--backend petsc``: start MPI and PETSc (one error line and exit 2 without
    them: run ``make mpi``) and silence every rank but 0."""
    if out_dir is not None or jobs is not None:
        raise click.UsageError("--backend petsc runs one mesh on all MPI ranks: give IN"
                               " and OUT, without --out-dir and --jobs", ctx=ctx)
    try:
        from .parallel.comm import session, silence_other_ranks

        silence_other_ranks(session())
    except PreshapeError as error:
        fail(error, debug)


INTERRUPTED = "preshape: interrupted, wrote the last accepted iterate"


def optimize_one(inputs: Path, output: Path, *, problem, options, quiet: bool,
                 verbose: bool = False, announce: bool = True, **run):
    """Run :func:`~preshape_cli.runner.optimize_file` with the progress display, the
    notes on stderr and SIGINT/SIGTERM stopping after the current iteration (on rank 0
    of ``--backend petsc``: writing OUT at once, :func:`stop_on_signals`)."""
    from .descent import StopReason
    from .runner import optimize_file

    display = Display(quiet, verbose)
    last, run_file = None, optimize_file
    if options.backend == "petsc":
        from .parallel.runner import LastIterate, optimize_file_petsc

        last = LastIterate()
        run_file = partial(optimize_file_petsc, last=last)

    def notify(text: str) -> None:
        if not quiet:
            click.echo(text, err=True)

    try:
        with stop_on_signals(last) as flag, display:
            def callback(record):
                display.update(record)
                return flag["stop"]

            summary = run_file(inputs, output, problem, options, callback=callback,
                               notify=notify, **run)
    except Interrupted:
        end_interrupted()
    if not quiet and announce:
        click.echo(summary.message, err=True)
    if summary.stop_reason == StopReason.INTERRUPTED:
        click.echo(INTERRUPTED, err=True)
    return summary


def end_interrupted() -> NoReturn:
    """Rank 0 of ``--backend petsc`` after writing OUT on a signal: the serial line and
    exit 130 at once, without MPI_Finalize (it would wait for the other ranks, which may
    be blocked in a collective; mpiexec ends them when rank 0 exits)."""
    click.echo(INTERRUPTED, err=True)
    sys.stdout.flush()
    os._exit(EXIT_INTERRUPTED)


# registers info, quality, convert, plot, sample, derivative
from . import cli_inspect  # noqa: E402,F401

if __name__ == "__main__":
    main()
