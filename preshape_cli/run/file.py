"""One serial run of ``preshape optimize``: from IN to OUT with log, series and summary.

:func:`optimize_file_serial` checks the paths, reads IN, builds the problem, runs the
descent with the log and series writers attached (:func:`recording`), writes OUT
atomically and returns the :class:`~preshape_cli.run.summary.RunSummary` that ``--json``
prints. It never prints: notes go to ``notify``, iterations to ``callback``.
:func:`preshape_cli.api.optimize_file` chooses it or the PETSc backend's.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from preshape_cli.errors import InputError
from preshape_cli.io.files import same_file
from preshape_cli.io.read import read_mesh
from preshape_cli.io.write import check_output_path
from preshape_cli.options import Options, Problem
from preshape_cli.problem.build import Prepared, prepare
from preshape_cli.run.descend import run_prepared
from preshape_cli.run.notes import run_notes
from preshape_cli.run.output import output_fields, write_result
from preshape_cli.run.repair import (
    check_untangled,
    improve_worst_cells,
    untangle_mesh,
    wants_worst_cell_stage,
)
from preshape_cli.run.summary import RunSummary, summarize
from preshape_cli.solve.outcome import LOG_FIELDS, IterationRecord

#: The angle term holds the density back when the target is not met and, at the last
#: iterate, :func:`~preshape_cli.solve.angle_rule.angle_term_holds` (ANGLE_SHARE, CANCELLED).


def optimize_file_serial(inputs, output, problem: Problem, options: Options, *, log=None,
                         series=None, every: int = 1, in_place: bool = False,
                         callback=None, notify) -> RunSummary:
    """:func:`preshape_cli.api.optimize_file` with the serial backend (``notify`` given)."""
    from preshape_cli.io.log import LogWriter
    from preshape_cli.io.series import series_writer as open_series

    start = time.perf_counter()
    inputs, output = Path(inputs), Path(output)
    if same_file(inputs, output) and not in_place:
        raise InputError(f"{output}: OUT is the same file as IN, give another OUT"
                         " or pass --in-place")
    check_output_path(output)
    mesh = read_mesh(inputs)
    for text in mesh.notes:  # the reader's, before any error
        notify(text)
    untangled = improved = None
    if options.untangle:  # a folded IN: track the density from its untangled mesh
        mesh, untangled, _ = untangle_mesh(mesh, problem, options)
        check_untangled(untangled)
    elif wants_worst_cell_stage(mesh, problem, options):
        mesh, improved = improve_worst_cells(mesh, problem, options)
    prepared = prepare(mesh, problem)
    for note in run_notes(mesh, problem, prepared):
        notify(note)
    log_writer = LogWriter(log, LOG_FIELDS) if log is not None else None
    series_writer = open_series(series, mesh, every) if series is not None else None
    writers = [w for w in (log_writer, series_writer) if w is not None]
    try:
        result = run_prepared(prepared, options,
                              recording(prepared, log_writer, series_writer, callback))
    finally:
        for writer in writers:
            writer.close()
    for text in write_result(output, result):
        notify(text)
    summary = summarize(result, inputs, output, time.perf_counter() - start,
                        str(series_writer.index_path) if series_writer is not None else None)
    if untangled is not None:
        summary.folded_before, summary.folded_after = (untangled.folded_before,
                                                       untangled.folded_after)
    summary.worst_cells = improved
    return summary


def recording(prepared: Prepared, log, series, callback):
    """The descent's callback: log record, series frame, then the caller's callback."""
    def iterate_fields(points: np.ndarray):
        return output_fields(prepared, points)[1:]

    def record_iteration(record: IterationRecord):
        if log is not None:
            log.write(record.as_dict())
        if series is not None:
            points = record.points  # the iterate itself (not logged)
            series.add(record.iteration, points, lambda p=points: iterate_fields(p))
        return callback(record) if callback is not None else False

    return record_iteration
