"""The ``preshape`` command line: the only module that imports click and rich.

Every :class:`~preshape_cli.errors.PreshapeError` becomes one line on stderr,
``preshape: error: <what>``, and its exit code; a traceback appears only with
``--debug``. stdout stays empty except for ``--json``.
"""

from __future__ import annotations

import os

# The work is sparse and memory-bound: BLAS threads only contend (measured: a 12k-long
# dot product is 7x slower with threads on a loaded 2-core machine). Users can override.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import json
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import click

from . import __version__
from .errors import (
    EXIT_CONVERGENCE,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_MAX_ITER,
    EXIT_OK,
    InputError,
    OutputError,
    PreshapeError,
)
from .options import DEFAULT_BOUNDARY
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
    """Per-iteration output: a rich live table on a TTY, plain lines on a pipe, or none.

    ``verbose`` adds the smallest radius ratio and the shape deviation to each line.
    Colour and the live display only appear on a terminal, never with NO_COLOR set
    (colour) or on a pipe (both).
    """

    BASE = f"{'iter':>5} {'J':>12} {'||U||':>11} {'step':>9} {'trials':>6} {'err_p99':>9}"
    EXTRA = f" {'min_q':>8} {'shape_dev':>10}"

    def __init__(self, quiet: bool, verbose: bool = False):
        self.quiet = quiet
        self.verbose = verbose
        self.live = None
        self.started = False

    @property
    def HEADER(self) -> str:  # noqa: N802 - kept from when it was a constant
        return self.BASE + (self.EXTRA if self.verbose else "")

    def line(self, r) -> str:
        text = (f"{r.iteration:5d} {r.J:12.6e} {r.grad_norm:11.4e} {r.step:9.3g}"
                f" {r.line_search_trials:6d} {r.density_error_p99:9.4f}")
        if self.verbose:
            text += f" {r.min_quality:8.4f} {r.shape_deviation:10.3e}"
        return text

    def __enter__(self):
        return self

    def _start(self) -> None:
        # Started on the first record, so that an error before it is the only output.
        self.started = True
        if sys.stderr.isatty():
            from rich.console import Console
            from rich.live import Live

            console = Console(stderr=True, no_color=_no_color())
            self.live = Live("", console=console, transient=False, refresh_per_second=8)
            self.live.__enter__()
        else:
            click.echo(self.HEADER, err=True)

    def update(self, record) -> None:
        if self.quiet:
            return
        if not self.started:
            self._start()
        if self.live is not None:
            from rich.text import Text

            self.live.update(Text(self.HEADER + "\n" + self.line(record)))
        else:
            click.echo(self.line(record), err=True)

    def __exit__(self, *exc):
        if self.live is not None:
            self.live.__exit__(*exc)


def _no_color() -> bool:
    """NO_COLOR (https://no-color.org): set and not empty switches colour off."""
    return bool(os.environ.get("NO_COLOR"))


def _options_defaults():
    from .options import Options

    return Options()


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
            fail(error, _debug_requested())
        except MemoryError:
            fail(InputError("out of memory, use a smaller mesh or a machine with more memory"),
                 _debug_requested())
        except Exception as error:
            internal = PreshapeError(f"internal error: {type(error).__name__}: {error}"
                                     " (rerun with --debug and report it)")
            internal.exit_code = EXIT_INTERNAL
            internal.__cause__ = error
            if _debug_requested():
                import traceback

                traceback.print_exception(error)
            fail(internal, False)


def _debug_requested() -> bool:
    return "--debug" in sys.argv[1:] or bool(os.environ.get("PRESHAPE_DEBUG"))


@click.group(cls=Guarded, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="preshape")
def main() -> None:
    """preshape: move mesh nodes to a target density, keeping the shape (pre-shape calculus)."""


D = _options_defaults()


@main.command()
@click.argument("paths", nargs=-1, metavar="IN... [OUT]", type=click.Path(path_type=Path))
@click.option("--target", metavar="EXPR",
              help="Target node density q(x, y, z), normalised on the mesh [default: 1].")
@click.option("--target-field", metavar="NAME", help="Use point field NAME of IN as q.")
@click.option("--surface", metavar="NAME",
              help="Track this surface (3D) or curve (2D): a physical group name or number,"
                   " or FIELD:VALUE of a cell-data tag; the rest of the mesh is the hold-all.")
@click.option("--component", type=click.Choice(["tangential", "full", "normal"]),
              default="tangential", show_default=True,
              help="Surfaces: tangential keeps the shape; full distorts it; normal alone is a"
                   " minimal-surface (Plateau) flow.")
@click.option("--projection", type=click.Choice(["smooth", "polygon", "mesh", "cad", "none"]),
              help="Put tracked (and sliding boundary) nodes back onto the smooth"
                   " reconstruction through the input nodes (smooth), the input"
                   " triangulation (polygon; mesh is an alias), the --geometry (cad), or"
                   " nowhere [default: cad with --geometry, else smooth].")
@click.option("--geometry", type=click.Path(path_type=Path), metavar="FILE",
              help="CAD geometry of the surface (.geo, .step, .brep, .msh with its model).")
@click.option("--mu-max", type=click.FloatRange(min=0.0, min_open=True), default=30.0,
              show_default=True, help="Hold-all: Lamé parameter on the tracked surface.")
@click.option("--mu-min", type=click.FloatRange(min=0.0, min_open=True), default=5.0,
              show_default=True, help="Hold-all: Lamé parameter on the outer boundary.")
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
@click.option("--metric-update", type=click.IntRange(min=0), default=D.metric_update,
              show_default=True,
              help="Re-assemble the metric on the current mesh every N iterations (1: every"
                   " iteration, as in the paper; 0: the input mesh's metric, factorised once).")
@click.option("--shape-weight", type=click.FloatRange(min=0.0), default=D.shape_weight,
              show_default=True,
              help="Weight beta of the angle term added to J: it pushes up angles below"
                   " --min-angle (0: the paper's J, density only).")
@click.option("--min-angle", type=click.FloatRange(min=0.0, max=90.0, min_open=True,
                                                    max_open=True),
              metavar="DEGREES",
              help="Threshold of the angle term: corner angles of triangles, dihedral angles"
                   " of tetrahedra [default: 30 for triangles; tetrahedra: no angle term"
                   " unless given].")
@click.option("--holdall-shape-weight", type=click.FloatRange(min=0.0),
              default=D.holdall_shape_weight, show_default=True,
              help="Surfaces in a hold-all: weight of a mean-ratio shape term on the hold-all"
                   " cells, which keeps them from collapsing next to the surface.")
@click.option("--boundary", type=click.Choice(["fixed", "slide"]), default=DEFAULT_BOUNDARY,
              show_default=True,
              help="Volume meshes: let boundary nodes slide along the boundary (corners and"
                   " feature edges stay fixed), or keep them all fixed (the paper).")
@click.option("--feature-angle", type=click.FloatRange(min=0.0, max=180.0), default=30.0,
              show_default=True,
              help="With --boundary slide: boundary turning by more than this (degrees) is a"
                   " feature that stays fixed.")
@click.option("--log", "log_path", metavar="FILE",
              help="Per-iteration log, JSON Lines (.jsonl) or CSV (.csv). With --out-dir it"
                   " must contain {stem}, e.g. logs/{stem}.jsonl.")
@click.option("--series", "series_dir", metavar="DIR",
              help="Write the iterates with all fields to DIR/step_0000.vtu, ... and the"
                   " ParaView index DIR/series.pvd (timestep = iteration). With --out-dir"
                   " it must contain {stem}.")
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
def optimize(paths, target, target_field, surface, component, projection, geometry,
             mu_max, mu_min, alpha_le, alpha_l2, mu, step, step_rule,
             method, gtol, ftol, max_iter, solver, metric_update, shape_weight,
             min_angle, holdall_shape_weight, boundary,
             feature_angle, log_path, series_dir, every, out_dir,
             suffix, jobs, as_json, quiet, verbose, in_place, debug):
    """Relocate the nodes of IN to the target density and write OUT.

    Same cells, same order, same connectivity; boundary nodes stay on the boundary
    (with --boundary fixed: where they are).
    OUT gets point data g, target, density, displacement and cell data
    density_ratio (1 is perfect) and radius_ratio.

    Batch: preshape optimize A.msh B.msh ... --out-dir DIR [--jobs N] writes
    DIR/A.vtu, DIR/B.vtu, ... and one summary line per mesh on stdout; a mesh that
    fails does not stop the others, and the exit code is the worst of them.
    """
    import math

    ctx = click.get_current_context()
    for name, value in (("--mu-max", mu_max), ("--mu-min", mu_min), ("--alpha-le", alpha_le),
                        ("--alpha-l2", alpha_l2), ("--mu", mu), ("--step", step),
                        ("--gtol", gtol), ("--ftol", ftol), ("--shape-weight", shape_weight),
                        ("--holdall-shape-weight", holdall_shape_weight),
                        ("--feature-angle", feature_angle),
                        *((("--min-angle", min_angle),) if min_angle is not None else ())):
        if not math.isfinite(value):  # click's FloatRange lets nan and inf through
            raise click.BadParameter(f"{value} is not a finite number.", param_hint=f"'{name}'")
    if quiet and verbose:
        raise click.UsageError("-q/--quiet and -v/--verbose exclude each other", ctx=ctx)
    if every is not None and series_dir is None:
        raise click.UsageError("--every needs --series DIR", ctx=ctx)
    job = dict(
        problem=dict(target=target, target_field=target_field, surface=surface,
                     component=component, projection=projection, geometry=geometry,
                     mu_max=mu_max, mu_min=mu_min, boundary=boundary,
                     feature_angle=feature_angle),
        options=dict(alpha_le=alpha_le, alpha_l2=alpha_l2, mu=mu, step=step,
                     step_rule=step_rule, method=method, gtol=gtol, ftol=ftol,
                     max_iter=max_iter, solver=solver, metric_update=metric_update,
                     shape_weight=shape_weight, min_angle=min_angle,
                     holdall_shape_weight=holdall_shape_weight),
        in_place=in_place, every=every or 1, verbose=verbose)
    if out_dir is None:
        if suffix is not None or jobs is not None:
            raise click.UsageError("--suffix and --jobs need --out-dir DIR (batch mode)",
                                   ctx=ctx)
        if len(paths) != 2:
            raise click.UsageError(
                "give IN and OUT, or several inputs with --out-dir DIR"
                f" (got {len(paths)} path{'' if len(paths) == 1 else 's'})", ctx=ctx)
        try:
            summary, code = _optimize_one(
                paths[0], paths[1], quiet=quiet, announce=True,
                log_path=Path(log_path) if log_path is not None else None,
                series_dir=Path(series_dir) if series_dir is not None else None, **job)
        except PreshapeError as error:
            fail(error, debug)
        except MemoryError as error:
            fail(InputError(f"out of memory ({error}), use a smaller mesh"), debug)
        if as_json:
            click.echo(_json_line(summary))
        sys.exit(code)
    sys.exit(_optimize_batch(ctx, paths, out_dir, suffix or ".vtu", jobs or 1, job,
                             log_path=log_path, series_dir=series_dir, quiet=quiet,
                             as_json=as_json, debug=debug))


def _json_line(summary: dict) -> str:
    return json.dumps({k: (None if isinstance(v, float) and v != v else v)
                       for k, v in summary.items()})


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


def _optimize_one(inputs: Path, output: Path, *, problem, quiet, in_place, log_path,
                  options, series_dir: Path | None = None, every: int = 1,
                  verbose: bool = False, announce: bool = True) -> tuple[dict, int]:
    from .api import output_fields, prepare, run_prepared, write_result
    from .descent import LOG_FIELDS, OptimizeResult, Options, StopReason
    from .mesh_io import check_output_path, read_mesh, surface_groups
    from .records import LogWriter

    start = time.perf_counter()
    if (_same_file(inputs, output) or inputs.resolve() == output.resolve()) and not in_place:
        raise InputError(f"{output}: OUT is the same file as IN, give another OUT"
                         " or pass --in-place")
    check_output_path(output)
    mesh = read_mesh(inputs)
    options = Options(**options)
    prepared = prepare(mesh, mu=options.mu, **problem)
    if problem["surface"] is None and not quiet:
        counts = mesh.cell_counts()
        kind = "triangle" if counts.get("tetra") else "line" if counts.get("triangle") else None
        groups = surface_groups(mesh, kind) if kind else []
        if groups:
            click.echo(f"note: tracking the {'tetrahedra' if kind == 'triangle' else 'triangles'}"
                       f"; tagged {'surfaces' if kind == 'triangle' else 'curves'} you can track"
                       f" with --surface: {', '.join(groups)}", err=True)
    series = None
    if series_dir is not None:
        from .series import SeriesWriter

        series = SeriesWriter(series_dir, mesh, every)

        def iterate_fields(points):
            state = OptimizeResult(points, [], "running", prepared.problem)
            _, point_data, cell_data = output_fields(prepared, state)
            return point_data, cell_data
    log = LogWriter(log_path, LOG_FIELDS) if log_path is not None else None
    display = Display(quiet, verbose)
    try:
        with stop_on_signals() as flag, display:
            def callback(record):
                if log is not None:
                    log.write(record.as_dict())
                if series is not None:
                    points = record.points  # the iterate itself (not logged)
                    series.add(record.iteration, points,
                               lambda p=points: iterate_fields(p))
                display.update(record)
                return flag["stop"]

            result = run_prepared(prepared, options, callback)
    finally:
        if log is not None:
            log.close()
        if series is not None:
            series.close()
    write_result(output, result)
    fields = result.cell_fields()
    import numpy as np

    ratio = fields["density_ratio"]
    quality = fields["radius_ratio"]
    code = STOP_EXIT[result.stop_reason]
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
        "shape_deviation": result.history[-1].shape_deviation,
        "volume_change": result.history[-1].volume_change,
        "seconds": time.perf_counter() - start,
        "exit_code": code,
    }
    if series is not None:
        summary["series"] = str(series.index_path)
    if not quiet and announce:
        click.echo(f"{STOP_TEXT[result.stop_reason]} after {result.iterations} iterations,"
                   f" J {result.J0:.4e} -> {result.J:.4e}; wrote {output}", err=True)
    if result.stop_reason == StopReason.INTERRUPTED:
        click.echo("preshape: interrupted, wrote the last accepted iterate", err=True)
    return summary, code


# ------------------------------------------------------------------------------ batch


def _substitute(template: str | None, stem: str) -> Path | None:
    return None if template is None else Path(template.replace("{stem}", stem))


def _error_text(error: BaseException, path: Path) -> str:
    """The one-line error of ``error`` for mesh ``path`` (plus the expression caret)."""
    message = str(error)
    if not message.startswith(f"{path}:"):
        message = f"{path}: {message}"
    text = f"preshape: error: {message}"
    caret = getattr(error, "caret", None)
    if callable(caret) and caret():
        text += "\n" + caret()
    return text


def _batch_one(task: dict) -> dict:
    """Optimize one mesh of a batch; never raises: returns summary, code and error text."""
    inputs, output = Path(task["input"]), Path(task["output"])
    try:
        try:
            summary, code = _optimize_one(inputs, output, quiet=task["quiet"], announce=False,
                                          log_path=task["log_path"],
                                          series_dir=task["series_dir"], **task["job"])
            return {"summary": summary, "code": code, "error": None}
        except MemoryError as error:
            raise InputError(f"out of memory ({error}), use a smaller mesh") from None
    except PreshapeError as error:
        code, text, caught = getattr(error, "exit_code", 1), _error_text(error, inputs), error
    except Exception as error:  # a bug: report it for this mesh and go on with the others
        code, caught = EXIT_INTERNAL, error
        text = _error_text(PreshapeError(f"internal error: {type(error).__name__}: {error}"
                                         " (rerun with --debug and report it)"), inputs)
    if task["debug"]:
        import traceback

        traceback.print_exception(caught)
    summary = {"input": str(inputs), "output": str(output), "stop_reason": "error",
               "exit_code": code, "error": text.splitlines()[0][len("preshape: error: "):]}
    return {"summary": summary, "code": code, "error": text}


def _worker_init() -> None:
    """Worker processes: one BLAS thread each, and no progress output."""
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"


def _summary_line(summary: dict) -> str:
    """input, status, iterations, J0->J, output, separated by tabs."""
    if summary.get("stop_reason") == "error":
        return "\t".join([summary["input"], f"error({summary['exit_code']})", "-", "-", "-"])
    return "\t".join([summary["input"], summary["stop_reason"], str(summary["iterations"]),
                      f"{summary['J0']:.4e}->{summary['J']:.4e}", summary["output"]])


def _optimize_batch(ctx, paths, out_dir: Path, suffix: str, jobs: int, job: dict, *,
                    log_path, series_dir, quiet, as_json, debug) -> int:
    """Optimize each of ``paths`` into ``out_dir``; returns the worst exit code."""
    from .mesh_io import check_output_path

    if not paths:
        raise click.UsageError("give at least one input mesh with --out-dir", ctx=ctx)
    for option, value, example in (("--log", log_path, "logs/{stem}.jsonl"),
                                   ("--series", series_dir, "series/{stem}")):
        if value is not None and "{stem}" not in value:
            raise click.UsageError(f"{option} in batch mode must contain {{stem}}, e.g."
                                   f" {option} {example}", ctx=ctx)
    if not suffix.startswith("."):
        suffix = "." + suffix
    stems: dict[str, Path] = {}
    for path in paths:
        if path.stem in stems and stems[path.stem] != path:
            raise click.UsageError(f"{stems[path.stem]} and {path} would both write"
                                   f" {out_dir / (path.stem + suffix)}, rename one", ctx=ctx)
        stems[path.stem] = path
    try:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            raise OutputError(f"{out_dir}: cannot create the output directory"
                              f" ({error.strerror or error}), check the path") from None
        check_output_path(out_dir / f"x{suffix}")
        for template in (log_path, series_dir):  # their folders, like DIR, are created
            if template is not None:
                for path in paths:
                    folder = _substitute(template, path.stem).parent
                    try:
                        folder.mkdir(parents=True, exist_ok=True)
                    except OSError as error:
                        raise OutputError(f"{folder}: cannot create the folder"
                                          f" ({error.strerror or error}), check the path"
                                          ) from None
    except PreshapeError as error:
        fail(error, debug)
    tasks = [dict(input=str(path), output=str(out_dir / f"{path.stem}{suffix}"),
                  log_path=_substitute(log_path, path.stem),
                  series_dir=_substitute(series_dir, path.stem),
                  job=job, quiet=quiet or jobs > 1, debug=debug) for path in paths]
    worst = EXIT_OK

    def report(outcome: dict) -> None:
        nonlocal worst
        worst = max(worst, outcome["code"])
        if outcome["error"] is not None:
            click.echo(outcome["error"], err=True)
        summary = outcome["summary"]
        click.echo(_json_line(summary) if as_json else _summary_line(summary))

    if jobs == 1 or len(tasks) == 1:
        for task in tasks:
            outcome = _batch_one(task)
            report(outcome)
            if outcome["code"] == EXIT_INTERRUPTED:
                break
        return worst
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), initializer=_worker_init,
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        try:
            for outcome in pool.map(_batch_one, tasks):
                report(outcome)
        except KeyboardInterrupt:
            pool.shutdown(wait=True, cancel_futures=True)
            click.echo("preshape: interrupted, the meshes not started were skipped", err=True)
            return max(worst, EXIT_INTERRUPTED)
    return worst


# --------------------------------------------------------------------- inspecting meshes


def _print_rows(rows: list[tuple[str, str]], title: str | None = None) -> None:
    """Label/value rows: a rich table on a TTY, aligned plain text on a pipe."""
    if sys.stdout.isatty():
        from rich.console import Console
        from rich.table import Table

        table = Table(title=title, show_header=False, title_justify="left")
        table.add_column(style="bold")
        table.add_column()
        for label, text in rows:
            table.add_row(label, text)
        Console(no_color=_no_color()).print(table)
    else:
        from .mesh_quality import aligned_text

        if title:
            click.echo(title)
        click.echo(aligned_text(rows))


@main.command()
@click.argument("mesh_path", metavar="MESH", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON on stdout.")
@click.option("--debug", is_flag=True, help="Show tracebacks of errors.")
def info(mesh_path, as_json, debug):
    """Show what MESH holds: points, cells, bounding box, physical groups, fields, quality."""
    from .mesh_io import read_mesh
    from .mesh_quality import info_rows, mesh_info

    try:
        summary = mesh_info(read_mesh(mesh_path))
    except PreshapeError as error:
        fail(error, debug)
    if as_json:
        click.echo(json.dumps(summary))
    else:
        _print_rows(info_rows(summary))
    sys.exit(EXIT_OK)


@main.command()
@click.argument("mesh_path", metavar="MESH", type=click.Path(path_type=Path))
@click.option("--min-angle", type=click.FloatRange(0.0, 180.0), metavar="DEG",
              help="Fail when the smallest angle (dihedral angle for tetrahedra) is below DEG.")
@click.option("--min-radius-ratio", type=click.FloatRange(0.0, 1.0), metavar="R",
              help="Fail when the smallest radius ratio (1 = regular) is below R.")
@click.option("--max-density-error", type=click.FloatRange(min=0.0), metavar="E",
              help="Fail when the 99th percentile of |density ratio - 1| against --target"
                   " is above E.")
@click.option("--target", metavar="EXPR",
              help="Target density q(x, y, z) that --max-density-error compares with.")
@click.option("--json", "as_json", is_flag=True,
              help="Print the report, thresholds and verdict as JSON on stdout.")
@click.option("--debug", is_flag=True, help="Show tracebacks of errors.")
def quality(mesh_path, min_angle, min_radius_ratio, max_density_error, target, as_json,
            debug):
    """Report the shape quality of MESH and check thresholds (exit 1 if one fails).

    Histograms of radius ratio and angles, min and percentiles per metric, then
    PASS/FAIL per threshold. The density error compares the node density of MESH as
    it is (preshape's g) with the target normalised on MESH, cell by cell.
    """
    from .errors import EXIT_QUALITY_FAILED, MeshError
    from .mesh_io import read_mesh
    from .mesh_quality import (
        check_thresholds,
        density_error,
        quality_cells,
        quality_report,
        quality_rows,
        text_histogram,
    )

    if max_density_error is not None and target is None:
        raise click.UsageError("--max-density-error needs --target EXPR",
                               ctx=click.get_current_context())
    try:
        mesh = read_mesh(mesh_path)
        selected = quality_cells(mesh)
        if selected is None:
            found = ", ".join(f"{n} {t}" for t, n in mesh.cell_counts().items()) or "no cells"
            raise MeshError(f"{mesh_path}: mesh has no triangles or tetrahedra ({found}),"
                            " quality needs them")
        report = quality_report(*selected)
        density = density_error(*selected, target) if target is not None else None
        checks = check_thresholds(report, min_angle=min_angle,
                                  min_radius_ratio=min_radius_ratio,
                                  max_density_error=max_density_error, density=density)
    except PreshapeError as error:
        fail(error, debug)
    passed = all(check["passed"] for check in checks)
    if as_json:
        out = {"path": str(mesh_path), **report}
        if density is not None:
            out["density"] = density
        click.echo(json.dumps({**out, "thresholds": checks, "passed": passed}))
    else:
        kind = report["angle"]["kind"]
        lines = [f"{mesh_path}: {report['cells']} {report['cell_type']} cells", "",
                 "radius ratio (1 = regular)",
                 text_histogram(report["histograms"]["radius_ratio"], fmt="{:.1f}"), "",
                 f"{kind}s (degrees)",
                 text_histogram(report["histograms"]["angle"], fmt="{:.0f}"), ""]
        click.echo("\n".join(lines))
        rows = quality_rows(report)[1:]
        if density is not None:
            ratio = density["ratio"]
            rows.append(("density ratio", "  ".join(
                f"{k} {v:.4g}" if v is not None else f"{k} n/a" for k, v in ratio.items())))
            rows.append(("density error", f"p99 {density['error_p99']:.4g}"
                                          f"  max {density['error_max']:.4g}"
                                          f"  (|ratio - 1| against {target})"))
        _print_rows(rows)
        click.echo("")
        if not checks:
            click.echo("thresholds: none given (--min-angle, --min-radius-ratio,"
                       " --max-density-error)")
        for check in checks:
            value = "n/a" if check["value"] is None else f"{check['value']:.4g}"
            click.echo(f"{'PASS' if check['passed'] else 'FAIL'}  {check['text']}"
                       f" (is {value})")
    sys.exit(EXIT_OK if passed else EXIT_QUALITY_FAILED)


@main.command()
@click.argument("paths", nargs=-1, metavar="[MESH] OUT", type=click.Path(path_type=Path))
@click.option("--log", "log_path", type=click.Path(path_type=Path), metavar="LOG",
              help="Plot J and ||U|| per iteration of an optimize --log file instead.")
@click.option("--field", metavar="NAME",
              help="Cell or point field to colour by [default: density_ratio if present].")
@click.option("--edges/--no-edges", default=True, show_default=True, help="Draw cell edges.")
@click.option("--size", nargs=2, type=click.IntRange(16, 8192), default=(1024, 768),
              show_default=True, metavar="W H", help="Image size in pixels.")
@click.option("--debug", is_flag=True, help="Show tracebacks of errors.")
def plot(paths, log_path, field, edges, size, debug):
    """Render MESH to the image OUT (.png), or with --log LOG, its J and ||U|| curves.

    Planar meshes are seen from above, surfaces from an isometric camera, tetrahedral
    meshes cut in half. Works without a display (off-screen rendering).
    """
    ctx = click.get_current_context()
    if log_path is not None:
        if len(paths) != 1:
            raise click.UsageError("with --log give only OUT: preshape plot --log LOG OUT",
                                   ctx=ctx)
        if field is not None:
            raise click.UsageError("--field does not apply to --log plots", ctx=ctx)
    elif len(paths) != 2:
        raise click.UsageError("give MESH and OUT (or --log LOG OUT)", ctx=ctx)
    from .plotting import plot_log, plot_mesh

    out = paths[-1]
    try:
        if log_path is not None:
            plot_log(log_path, out, size=size)
        else:
            from .mesh_io import read_mesh

            plot_mesh(read_mesh(paths[0]), out, field=field, show_edges=edges, size=size)
    except PreshapeError as error:
        fail(error, debug)
    click.echo(f"wrote {out}", err=True)
    sys.exit(EXIT_OK)


@main.command()
@click.argument("name", required=False, metavar="[NAME")
@click.argument("out", required=False, metavar="OUT]", type=click.Path(path_type=Path))
@click.option("--size", type=click.FloatRange(min=0.0, min_open=True), metavar="H",
              help="Element size h [default: the sample's own].")
@click.option("--debug", is_flag=True, help="Show tracebacks of errors.")
def sample(name, out, size, debug):
    """List the sample meshes, or generate sample NAME into OUT (needs gmsh).

    The format of OUT follows its extension (.msh by default).
    """
    from .gmsh_tools import SAMPLES, generate_sample

    ctx = click.get_current_context()
    if name is None:
        if size is not None:
            raise click.UsageError("--size needs NAME and OUT", ctx=ctx)
        width = max(len(n) for n in SAMPLES)
        for sample_name, entry in SAMPLES.items():
            click.echo(f"{sample_name:<{width}}  {entry.description}"
                       f" (size {entry.default_size:g})")
        sys.exit(EXIT_OK)
    if out is None:
        raise click.UsageError(f"give OUT, the file to write: preshape sample {name} OUT",
                               ctx=ctx)
    try:
        try:
            generate_sample(name, out, size)
        except ImportError as error:
            raise InputError(f"generating samples needs gmsh ({error}), install it with"
                             " pip install 'preshape[gmsh]'") from None
    except PreshapeError as error:
        fail(error, debug)
    click.echo(f"wrote {out}", err=True)
    sys.exit(EXIT_OK)

@main.command()
@click.argument("inputs", metavar="IN", type=click.Path(path_type=Path))
@click.argument("output", metavar="OUT", type=click.Path(path_type=Path))
@click.option("--target", metavar="EXPR", help="Target node density q(x, y, z) [default: 1].")
@click.option("--target-field", metavar="NAME", help="Use point field NAME of IN as q.")
@click.option("--surface", metavar="NAME", help="Surface or curve to take the derivative on.")
@click.option("--alpha-le", type=click.FloatRange(min=0.0, min_open=True), default=D.alpha_le,
              show_default=True, help="Weight of the elasticity term of the metric.")
@click.option("--alpha-l2", type=click.FloatRange(min=0.0, min_open=True), default=D.alpha_l2,
              show_default=True, help="Weight of the L2 term of the metric.")
@click.option("--mu-max", type=click.FloatRange(min=0.0, min_open=True), default=30.0,
              show_default=True, help="Hold-all: Lamé parameter on the tracked surface.")
@click.option("--mu-min", type=click.FloatRange(min=0.0, min_open=True), default=5.0,
              show_default=True, help="Hold-all: Lamé parameter on the outer boundary.")
@click.option("--debug", is_flag=True, help="Show tracebacks of errors.")
def derivative(inputs, output, target, target_field, surface, alpha_le, alpha_l2, mu_max,
               mu_min, debug):
    """Write the pre-shape derivative of IN and its normal/tangential split to OUT.

    Point fields: derivative_full (nodal DJ), gradient_full, gradient_tangential and
    gradient_normal (their representations U in the elasticity metric; the last two
    add up to the first). The paper's decomposition figure uses the sphere with a
    target proportional to x.
    """
    import numpy as np

    from .api import derivative as api_derivative
    from .mesh_io import read_mesh, write_mesh

    try:
        prepared, fields = api_derivative(read_mesh(inputs), target=target,
                                          target_field=target_field, surface=surface,
                                          mu_max=mu_max, mu_min=mu_min, alpha_le=alpha_le,
                                          alpha_l2=alpha_l2, solver="direct")
        mesh = prepared.mesh
        if mesh.points.shape[1] == 3:
            fields = {k: np.column_stack([v, np.zeros((len(v), 3 - v.shape[1]))])
                      for k, v in fields.items()}
        write_mesh(output, mesh, mesh.points, fields, {})
    except PreshapeError as error:
        fail(error, debug)


if __name__ == "__main__":
    main()
