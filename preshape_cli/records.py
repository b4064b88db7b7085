"""Iteration logs: JSON Lines (.jsonl) or CSV (.csv), flushed per record, atomic.

The log is written to a temporary file beside its target, flushed after every
iteration (so a crash leaves the partial log in the temporary file for inspection),
and renamed onto the target when the writer is closed.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

from .errors import OutputError

LOG_FORMATS = (".jsonl", ".csv")


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class LogWriter:
    """Writes one record (a dict with fixed keys ``fields``) per iteration."""

    def __init__(self, path: str | os.PathLike, fields: tuple[str, ...]):
        self.path = Path(path)
        self.fields = fields
        suffix = self.path.suffix.lower()
        if suffix not in LOG_FORMATS:
            raise OutputError(f"{self.path}: unknown log format {suffix or '(none)'!r},"
                              f" use {' or '.join(LOG_FORMATS)}")
        folder = self.path.parent
        if not folder.is_dir():
            raise OutputError(f"{self.path}: folder {folder} does not exist, create it first")
        if self.path.is_dir():  # found now, not after the whole run when renaming onto it
            raise OutputError(f"{self.path}: is a directory, give a log file name")
        self.tmp = folder / f".{self.path.name}.preshape-{os.getpid()}.tmp"
        try:
            self.handle = self.tmp.open("w", newline="")
        except OSError as error:
            raise OutputError(f"{self.path}: cannot be written ({error.strerror}),"
                              " check the folder's permissions") from None
        self.csv = None
        if suffix == ".csv":
            self.csv = csv.DictWriter(self.handle, fieldnames=list(fields))
            self.csv.writeheader()

    def write(self, record: dict) -> None:
        row = {key: _clean(record[key]) for key in self.fields}
        try:
            if self.csv is not None:
                self.csv.writerow(row)
            else:
                self.handle.write(json.dumps(row) + "\n")
            self.handle.flush()
        except OSError as error:
            raise OutputError(f"{self.path}: cannot be written ({error.strerror}),"
                              " check free space") from None

    def close(self) -> None:
        """Flush, close and rename the temporary file onto the target."""
        try:
            self.handle.close()
            os.replace(self.tmp, self.path)
        except OSError as error:
            self.tmp.unlink(missing_ok=True)
            raise OutputError(f"{self.path}: cannot be written ({error.strerror}),"
                              " check the folder's permissions") from None

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_log(path: str | os.PathLike) -> list[dict]:
    """Read a log written by :class:`LogWriter` back into a list of dicts."""
    path = Path(path)
    with path.open() as handle:
        if path.suffix.lower() == ".csv":
            return [{k: (float(v) if v not in ("", None) else None) for k, v in row.items()}
                    for row in csv.DictReader(handle)]
        return [json.loads(line) for line in handle if line.strip()]
