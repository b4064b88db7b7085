"""Typed errors of preshape.

Every error preshape raises on purpose is a :class:`PreshapeError`. Each child also
inherits the builtin exception a Python user would expect (``ValueError`` for bad
input, ``OSError`` for output problems), so library callers can catch either.

The CLI maps each class to one line on stderr and to its ``exit_code``; the table of
exit codes lives here so that the CLI, the README and the tests cannot drift.
"""

from __future__ import annotations

#: Exit codes of the ``preshape`` command, by meaning.
EXIT_OK = 0
EXIT_QUALITY_FAILED = 1
EXIT_USAGE = 2
EXIT_INPUT = 3
EXIT_MESH = 4
EXIT_EXPRESSION = 5
EXIT_MAX_ITER = 6
EXIT_CONVERGENCE = 7
EXIT_OUTPUT = 8
EXIT_STALLED = 9
EXIT_INTERNAL = 70
EXIT_INTERRUPTED = 130

EXIT_CODES = {
    EXIT_OK: "success: converged (optimize) or all thresholds hold (quality)",
    EXIT_QUALITY_FAILED: "quality: a threshold is violated",
    EXIT_USAGE: "usage error: unknown option, out-of-range number (click)",
    EXIT_INPUT: "input error: missing, unreadable or unsupported file",
    EXIT_MESH: "mesh error: no simplices, inverted cells, bad coordinates, unknown tag",
    EXIT_EXPRESSION: "target error: bad expression, or target not finite and positive",
    EXIT_MAX_ITER: "optimize: iteration cap hit before a tolerance was reached",
    EXIT_CONVERGENCE: "optimize: no descent step could be found (line search failed), or"
                      " nodes kept on a geometry left it",
    EXIT_OUTPUT: "output error: cannot write the output file",
    EXIT_STALLED: "optimize: stalled, a tolerance was met but the density term of J fell"
                  " by less than 1%",
    EXIT_INTERNAL: "internal error: a bug in preshape (rerun with --debug and report it)",
    EXIT_INTERRUPTED: "interrupted (SIGINT/SIGTERM): last accepted iterate written",
}

#: The exit code of a batch, from its meshes' codes: the first of these that occurs.
#: An interruption first, then a bug, then the errors that left a mesh unoptimized
#: (input, mesh, target, output), then the runs that ended without reaching their goal
#: (line search failed, iteration cap, stalled), then success. Every mesh keeps its own
#: code in its summary line.
BATCH_PRECEDENCE = (EXIT_INTERRUPTED, EXIT_INTERNAL, EXIT_INPUT, EXIT_MESH, EXIT_EXPRESSION,
                    EXIT_OUTPUT, EXIT_CONVERGENCE, EXIT_MAX_ITER, EXIT_STALLED, EXIT_OK)


def batch_exit_code(codes) -> int:
    """The exit code of a batch whose meshes ended with ``codes``
    (:data:`BATCH_PRECEDENCE`; a code not listed there comes right after the bugs)."""
    codes = set(codes)
    for code in BATCH_PRECEDENCE[:2]:
        if code in codes:
            return code
    other = sorted(codes - set(BATCH_PRECEDENCE))
    if other:
        return other[0]
    return next((code for code in BATCH_PRECEDENCE if code in codes), EXIT_OK)


class Interrupted(BaseException):
    """Rank 0 of a ``--backend petsc`` run wrote the last accepted iterate to OUT from its
    signal handler and ends the run now, alone (see
    :class:`~preshape_cli.parallel.runner.LastIterate`). Not an error and not an
    Exception, so that no handler on the way takes it for a failure; the CLI prints the
    serial "interrupted" line and exits with :data:`EXIT_INTERRUPTED`."""


class PreshapeError(Exception):
    """Root of all errors raised by preshape on purpose."""

    exit_code = EXIT_INPUT


class InputError(PreshapeError, ValueError):
    """An input file or option value that cannot be used."""

    exit_code = EXIT_INPUT


class OptionError(InputError):
    """An option value that is out of range, of the wrong type, or conflicts with
    another option; the message names the option. Exit code 2, as click's usage errors."""

    exit_code = EXIT_USAGE


class MeshError(InputError):
    """A mesh that can be read but not optimized (no simplices, inverted cells, ...)."""

    exit_code = EXIT_MESH


class ExpressionError(InputError):
    """A target expression that is refused, or a target that is not finite and > 0.

    ``column`` is the 0-based column of the offending character in ``source`` when
    the error points at one; ``str(error)`` is then one line with the reason, the
    1-based column and the source (a log that keeps the last line keeps all three).
    """

    exit_code = EXIT_EXPRESSION

    def __init__(self, message: str, source: str | None = None, column: int | None = None):
        self.message = message
        self.source = source
        self.column = column
        super().__init__(message)

    def __str__(self) -> str:
        if self.source is None or self.column is None:
            return self.message
        return f"{self.message} at column {self.column + 1}: {self.source!r}"


class ConvergenceError(PreshapeError, RuntimeError):
    """The descent cannot continue (no admissible step, non-finite objective)."""

    exit_code = EXIT_CONVERGENCE


class OutputError(PreshapeError, OSError):
    """An output file cannot be written."""

    exit_code = EXIT_OUTPUT


def plural(count: int, noun: str) -> str:
    """'1 cell', '2 cells'."""
    return f"{count} {noun}{'' if count == 1 else 's'}"
