"""The results CSV of ``wirenet detect`` (contract 3): append-only, flushed per batch, resumable.

A run killed at any moment leaves a file whose complete lines are all valid rows; at most the
last line is partial. Opening it again drops that partial line and reports which paths are done,
so a rerun with the same ``--out`` neither loses nor repeats a row.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Iterable, Mapping

__all__ = ["RESULT_COLUMNS", "ResultsFile", "format_row"]

RESULT_COLUMNS: tuple[str, ...] = ("path", "found", "x", "score", "error", "view", "camera", "preset",
                                   "width", "height")


def format_row(*, path: str, found: bool = False, x: float | None = None, score: float | None = None,
               error: str = "", **extra: object) -> dict[str, str]:
    """One CSV row: ``found`` as true/false, ``x`` blank when not found, ``error`` on one line."""
    row = {"path": path, "found": "true" if found else "false",
           "x": "" if (x is None or not found) else f"{x:.4f}",
           "score": "" if score is None else f"{score:.6g}",
           "error": " ".join(str(error).split())}
    for key, value in extra.items():
        row[key] = "" if value is None else str(value)
    return row


class ResultsFile:
    """An append-only results CSV that knows which paths it already holds.

    Args:
        path: the CSV file; created with a header when missing or empty.

    Example:
        >>> import tempfile, os
        >>> out = os.path.join(tempfile.mkdtemp(), "r.csv")
        >>> with ResultsFile(out) as results:
        ...     results.append([format_row(path="a.jpg", found=True, x=12.5, score=3)])
        >>> "a.jpg" in ResultsFile(out).done
        True
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.done: set[str] = set()
        self.done_rows: dict[str, dict[str, str]] = {}  # the rows already in the file, by path
        self._handle = None
        self._columns: tuple[str, ...] = RESULT_COLUMNS
        if self.path.exists() and self.path.stat().st_size > 0:
            self._load_existing()

    def _load_existing(self) -> None:
        raw = self.path.read_bytes()
        if not raw.endswith(b"\n"):
            # A kill in the middle of a write leaves a partial last line: drop it, its image is redone.
            cut = raw.rfind(b"\n") + 1
            with open(self.path, "r+b") as handle:
                handle.truncate(cut)
            raw = raw[:cut]
        reader = csv.DictReader(io.StringIO(raw.decode("utf-8")))
        if reader.fieldnames is None:
            return
        if "path" not in reader.fieldnames:
            raise ValueError(f"{self.path}: exists but is not a wirenet results file (no 'path' column); "
                             f"choose another --out")
        self._columns = tuple(reader.fieldnames)
        for row in reader:
            self.done.add(row["path"])
            self.done_rows[row["path"]] = row

    def __enter__(self) -> "ResultsFile":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def append(self, rows: Iterable[Mapping[str, str]]) -> None:
        """Write rows and make them durable (flush + fsync) before returning."""
        rows = list(rows)
        if not rows:
            return
        if self._handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            new = not self.path.exists() or self.path.stat().st_size == 0
            self._handle = open(self.path, "a", newline="", encoding="utf-8")
            if new:
                csv.writer(self._handle).writerow(self._columns)
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=self._columns, extrasaction="ignore", restval="")
        writer.writerows(rows)
        # One write call per batch: a kill leaves whole rows plus at most one partial line.
        self._handle.write(buffer.getvalue())
        self._handle.flush()
        os.fsync(self._handle.fileno())
        self.done.update(row["path"] for row in rows)

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
