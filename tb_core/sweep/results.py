"""A sweep's folder: its spec, the journal of finished runs (one JSON line each, appended as each run ends, so that
an interrupted sweep keeps what it finished), the per-run traces when asked, and the table (Parquet and CSV) of the
current spec's cases in case order."""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

JOURNAL, TABLE_PARQUET, TABLE_CSV, TRACES = "runs.jsonl", "results.parquet", "results.csv", "traces"
# the first columns of the table, in this order; the rest follow in the order the rows bring them
LEADING = ("case", "case_id", "scenario")
TRAILING = ("wall_time", "status", "error")


class Journal:
    """The finished runs of a sweep folder, by case id; `add` appends one and flushes it to disk."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.path = folder / JOURNAL
        self.rows: dict[str, dict[str, Any]] = {}
        if self.path.exists():
            text = self.path.read_text()
            if text and not text.endswith("\n"):
                # the line a killed sweep was writing: dropped, so that the next row starts a line of its own
                text = text[: text.rfind("\n") + 1]
                log.warning("%s: an unfinished last line, dropped (its run runs again)", self.path)
                self.path.write_text(text)
            for number, line in enumerate(text.splitlines(), 1):
                try:
                    row = json.loads(line)
                except json.JSONDecodeError:  # a line edited by hand: its run runs again
                    log.warning("%s:%d: not a JSON row, ignored", self.path, number)
                    continue
                self.rows[row["case_id"]] = row

    def add(self, row: dict[str, Any]) -> None:
        trace = row.pop("_trace", None)
        if trace is not None:
            (self.folder / TRACES).mkdir(exist_ok=True)
            (self.folder / TRACES / f"{row['case_id']}.csv").write_text(trace)
        with self.path.open("a") as f:
            f.write(json.dumps(row) + "\n")  # floats at repr precision, NaN as NaN: read back to the same doubles
            f.flush()
        self.rows[row["case_id"]] = row


def table_columns(rows: Sequence[dict[str, Any]], varied: Sequence[str]) -> list[str]:
    """Identity, the varied keys, then every other column the rows have (merits, thresholds), then the run's
    wall time, status and error; the journal's own entries (`_measures`) are not columns."""
    columns = [*LEADING, *varied]
    for row in rows:
        columns += [c for c in row if c not in columns and c not in TRAILING and not c.startswith("_")]
    return [*columns, *TRAILING]


def write_table(folder: Path, rows: Sequence[dict[str, Any]], varied: Sequence[str]) -> list[str]:
    """results.parquet and results.csv of the rows (in their order); the columns written."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = table_columns(rows, varied)
    arrays = {c: _array(pa, [row.get(c) for row in rows]) for c in columns}
    pq.write_table(pa.table(arrays), folder / TABLE_PARQUET)
    with (folder / TABLE_CSV).open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        writer.writerows([_cell(row.get(c)) for c in columns] for row in rows)
    return columns


def _array(pa: Any, values: list[Any]) -> Any:
    """A column: numbers as float64 (a missing one NaN) unless all are ints, bools or strings; mixed: strings."""
    present = [v for v in values if v is not None]
    if all(isinstance(v, bool) for v in present) and present:
        return pa.array(values, pa.bool_())
    if all(isinstance(v, int) and not isinstance(v, bool) for v in present) and len(present) == len(values):
        return pa.array(values, pa.int64())
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.array([math.nan if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else _cell(v) for v in values], pa.string())


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)  # reads back to the same double
    if isinstance(value, list | dict):
        return json.dumps(value)
    return str(value)


def read_table(folder: Path) -> list[dict[str, Any]]:
    """The Parquet table as rows (what tools read, and what the plots draw)."""
    import pyarrow.parquet as pq

    return pq.read_table(folder / TABLE_PARQUET).to_pylist()


def ordered(rows: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    return sorted(rows, key=lambda r: r["case"])
