"""The files of a sweep: the columns of its CSVs, and reading and appending their rows.

``runs.csv`` has one row per task (``FIELDS``: the task's key ``TASK_FIELDS``, then its results
``RESULT_FIELDS``), ``speed.csv`` one per speed run (``SPEED_FIELDS``). Rows are appended and
flushed one at a time, so an interrupted sweep leaves complete rows and at most one line cut
short, which :func:`read_rows` ignores: that is what resuming relies on.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
import csv
import math
import os
from pathlib import Path
from typing import Any, TextIO

TASK_FIELDS: tuple[str, ...] = ('scenario', 'strategy', 'solver', 'budget_s', 'seed')
# Radii (rad) at which a run's minima are also grouped (greedy by increasing cost: a minimum
# joins the first kept one within the radius), since distinct minima of WAREC-1 are rarely
# closer than 0.4 rad.
GROUP_RADII: tuple[float, ...] = (0.5, 1.0, 2.0)
GROUP_FIELDS: tuple[str, ...] = tuple(f'groups_{r:g}' for r in GROUP_RADII)
RESULT_FIELDS: tuple[str, ...] = (
    'local_solves', 'converged', 'feasible', 'certified', 'distinct', 'isolated', 'flat',
    'success', 'best_cost', 'mean_cost', 'median_cost', 'best_torque_cost',
    'best_nominal_distance', 'best_max_deviation', 'suggestions_nominal_distance', 'mean_hits',
    'max_hits', *GROUP_FIELDS,
    'time_to_first_s', 'maximization_s', 'elapsed_s', 'pairwise_distance', 'nominal_distance',
    'dropped', 'stop_reason', 'arm_solves', 'nominal_weight', 'load1', 'worker', 'engine',
    'error')
FIELDS: tuple[str, ...] = TASK_FIELDS + RESULT_FIELDS
SPEED_FIELDS: tuple[str, ...] = (
    'scenario', 'strategy', 'workers', 'repeat', 'budget_s', 'local_solves', 'feasible',
    'distinct', 'isolated', 'elapsed_s', 'solves_per_s', 'feasible_per_s', 'distinct_per_s',
    'time_to_first_s', 'maximization_s', 'best_cost', 'load1', 'engine')


def format_budget(budget_s: float) -> str:
    """A budget as written in the CSV (no float noise, so keys compare as strings)."""
    return f'{budget_s:g}'


def format_arm_solves(arm_solves: Sequence[tuple[str, int]]) -> str:
    """``auto``'s starts per arm as written in the CSV: 'nominal:3 mpm:10 uniform:2'."""
    return ' '.join(f'{name}:{count}' for name, count in arm_solves)


def parse_arm_solves(text: str) -> dict[str, int]:
    """The inverse of :func:`format_arm_solves` (empty for the other strategies)."""
    return {name: int(count) for name, count in (item.split(':') for item in text.split())}


def parse_float(value: str) -> float:
    """A CSV cell as a number (NaN when it is not one: empty, or an error row's)."""
    try:
        return float(value)
    except ValueError:
        return math.nan


def read_rows(path: Path, fields: Sequence[str] = FIELDS) -> list[dict[str, str]]:
    """The complete rows of a results CSV (a line cut short by an interruption is ignored).

    Raises:
        ValueError: the file's header is not ``fields`` (a CSV from another version).

    """
    if not path.exists() or path.stat().st_size == 0:
        return []
    with path.open(newline='') as stream:
        reader = csv.reader(stream)
        header = next(reader, None)
        if header is None:
            return []
        if tuple(header) != tuple(fields):
            raise ValueError(f'{path}: unexpected header {header}; move the file away or use '
                             'another --out directory')
        return [dict(zip(fields, row)) for row in reader if len(row) == len(fields)]


class CsvAppender:
    """Appends rows to a CSV, writing the header first if the file is new; flushed per row."""

    def __init__(self, path: Path, fields: Sequence[str]) -> None:
        """Open ``path`` for appending; a last line cut short is terminated first."""
        self.fields = tuple(fields)
        path.parent.mkdir(parents=True, exist_ok=True)
        new = not path.exists() or path.stat().st_size == 0
        if not new:
            with path.open('rb') as raw:
                raw.seek(-1, os.SEEK_END)
                unterminated = raw.read(1) != b'\n'
        self._stream: TextIO = path.open('a', newline='')
        self._writer = csv.writer(self._stream)
        if new:
            self._writer.writerow(self.fields)
        elif unterminated:
            self._stream.write('\r\n')
        self._stream.flush()

    def write(self, row: dict[str, Any]) -> None:
        """Append one row and flush it to the OS."""
        self._writer.writerow([_cell(row.get(f, '')) for f in self.fields])
        self._stream.flush()

    def close(self) -> None:
        """Close the file."""
        self._stream.close()


def write_csv(path: Path, fields: Sequence[str], rows: Iterable[dict[str, Any]]) -> None:
    """Write (replace) a CSV."""
    with path.open('w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(fields)
        for row in rows:
            writer.writerow([_cell(row.get(f, '')) for f in fields])


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else repr(value)
    return str(value)

