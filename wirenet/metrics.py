"""Detection rate and localisation error, and the Table IX-style report beside the paper's numbers.

Definitions (the same for every method):

- An image with a wire counts as right when the detector found one and ``|x - truth| <= 3 px``
  at 4000 px width (scaled with the image's width, so 0.75 px at 1000 px).
- An image without a wire counts as right when nothing was found.
- Detection rate = right / all images of the cell. A file the detector could not read counts as not found.
- Localisation error: median and 95th percentile of ``|x - truth|`` in pixels over the wire images
  where a wire was found (right or wrong), so a large p95 shows wrong picks.
"""

from __future__ import annotations

import csv
import math
import os
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Iterable, Sequence

import numpy as np

from wirenet import paper
from wirenet.data import infer_session, infer_view

__all__ = ["TOLERANCE_PX_AT_4000", "Label", "load_labels", "load_results", "match_labels", "CellScore",
           "score_cells", "table_ix_markdown", "cells_csv_rows"]

TOLERANCE_PX_AT_4000 = 3.0


@dataclass(frozen=True)
class Label:
    file: str
    x: float | None
    width: int | None = None
    session: int | None = None
    view: str | None = None
    #: the wire's slope dx/dy in the undistorted frame (a twin's ``tilt`` column), when known
    tilt: float | None = None


def _float_or_none(text: str | None) -> float | None:
    if text is None or str(text).strip() == "":
        return None
    value = float(text)
    return value if math.isfinite(value) else None


def _int_or_none(text: str | None) -> int | None:
    value = _float_or_none(text)
    return None if value is None else int(value)


def load_labels(path: str | os.PathLike) -> dict[str, Label]:
    """Read a contract-4 labels file (columns ``file,x``; others optional) keyed by ``file``."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        missing = {"file", "x"} - set(reader.fieldnames or ())
        if missing:
            raise ValueError(f"{path}: labels need the columns file,x; missing {', '.join(sorted(missing))}")
        labels = {}
        for line, row in enumerate(reader, start=2):
            try:
                labels[_normalise(row["file"])] = Label(
                    file=row["file"], x=_float_or_none(row["x"]), width=_int_or_none(row.get("width")),
                    session=_int_or_none(row.get("session")), view=row.get("view") or None,
                    tilt=_float_or_none(row.get("tilt")))
            except ValueError as exc:
                raise ValueError(f"{path}, line {line}: {exc}") from None
    return labels


def load_results(path: str | os.PathLike) -> list[dict[str, str]]:
    """Read a contract-3 results file (columns ``path,found,x,score,error`` at least)."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        missing = {"path", "found", "x", "score", "error"} - set(reader.fieldnames or ())
        if missing:
            raise ValueError(f"{path}: results need the columns path,found,x,score,error; "
                             f"missing {', '.join(sorted(missing))}")
        return list(reader)


def _normalise(file: str) -> str:
    return PurePosixPath(file.replace("\\", "/")).as_posix().lstrip("./")


def match_labels(results: Sequence[dict[str, str]], labels: dict[str, Label], *,
                 labels_root: str | os.PathLike | None = None) -> list[tuple[dict[str, str], Label | None]]:
    """Pair each result row with its label: by path relative to ``labels_root``, else by the longest path suffix."""
    by_suffix: dict[str, list[str]] = defaultdict(list)
    for key in labels:
        parts = key.split("/")
        for i in range(len(parts)):
            by_suffix["/".join(parts[i:])].append(key)
    root = os.path.realpath(labels_root) if labels_root is not None else None
    pairs = []
    for row in results:
        label = None
        if root is not None:
            rel = os.path.relpath(os.path.realpath(row["path"]), root)
            label = labels.get(_normalise(rel))
        if label is None:
            parts = _normalise(row["path"]).split("/")
            for i in range(len(parts)):
                keys = by_suffix.get("/".join(parts[i:]))
                if keys:
                    label = labels[keys[0]] if len(keys) == 1 else None
                    break
        pairs.append((row, label))
    return pairs


@dataclass
class CellScore:
    """Scores of one (view, session, method) cell."""

    view: str
    session: int | None
    method: str
    images: int
    right: int
    no_wire: int
    false_detections: int
    unreadable: int
    errors_px: list[float]

    @property
    def detection_rate(self) -> float:
        return 100.0 * self.right / self.images if self.images else float("nan")

    @property
    def median_error(self) -> float:
        return float(np.median(self.errors_px)) if self.errors_px else float("nan")

    @property
    def p95_error(self) -> float:
        return float(np.percentile(self.errors_px, 95)) if self.errors_px else float("nan")

    @property
    def paper_rate(self) -> float | None:
        table = paper.TABLE_IX.get(self.view, {}).get(self.method)
        if table is None or self.session not in paper.SESSIONS:
            return None
        return table[self.session - 1]


def score_cells(pairs: Iterable[tuple[dict[str, str], Label | None]], *, method: str | None = None) -> list[CellScore]:
    """Score matched (result, label) pairs per (view, session, method).

    The method comes from the result's ``preset`` column, else ``method``; rows without a label are skipped.
    """
    cells: dict[tuple[str, int | None, str], CellScore] = {}
    for row, label in pairs:
        if label is None:
            continue
        view = label.view or row.get("view") or infer_view(row["path"]) or "?"
        session = label.session if label.session is not None else infer_session(row["path"])
        name = method or row.get("preset") or row.get("method") or "?"
        cell = cells.setdefault((view, session, name), CellScore(view, session, name, 0, 0, 0, 0, 0, []))
        cell.images += 1
        found = str(row.get("found", "")).strip().lower() == "true"
        if row.get("error"):
            cell.unreadable += 1
            found = False
        x = _float_or_none(row.get("x")) if found else None
        if label.x is None:
            cell.no_wire += 1
            cell.false_detections += int(found)
            cell.right += int(not found)
            continue
        if found and x is not None:
            width = label.width or _int_or_none(row.get("width")) or paper.PAPER_IMAGE_SIZE[0]
            error = abs(x - label.x)
            cell.errors_px.append(error)
            cell.right += int(error <= TOLERANCE_PX_AT_4000 * width / paper.PAPER_IMAGE_SIZE[0])
    order = {v: i for i, v in enumerate(paper.VIEWS)}
    return sorted(cells.values(), key=lambda c: (order.get(c.view, 99), c.view, _method_order(c.method),
                                                 c.session if c.session is not None else 0))


def _method_order(method: str) -> tuple[int, str]:
    return (paper.METHODS.index(method) if method in paper.METHODS else len(paper.METHODS), method)


def _fmt(value: float | None, digits: int = 2) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def table_ix_markdown(cells: Sequence[CellScore]) -> str:
    """Detection rate per view x method (rows) and session (columns), ours beside the paper's, plus errors."""
    sessions = sorted({c.session for c in cells if c.session is not None}) or [None]
    grid: dict[tuple[str, str], dict[int | None, CellScore]] = defaultdict(dict)
    for c in cells:
        grid[(c.view, c.method)][c.session] = c
    head = "| view | method | " + " | ".join(f"session {s}" if s is not None else "all" for s in sessions)
    head += " | median err px | p95 err px | false det. |"
    lines = [head, "|" + "---|" * (len(sessions) + 5)]
    for (view, method), by_session in grid.items():
        cols = []
        for s in sessions:
            c = by_session.get(s)
            if c is None:
                cols.append("")
                continue
            paper_rate = c.paper_rate
            cols.append(_fmt(c.detection_rate, 1) + (f" ({_fmt(paper_rate, 1)})" if paper_rate is not None else ""))
        errors = [e for c in by_session.values() for e in c.errors_px]
        false_det = sum(c.false_detections for c in by_session.values())
        no_wire = sum(c.no_wire for c in by_session.values())
        lines.append(f"| {view} | {method} | " + " | ".join(cols)
                     + f" | {_fmt(float(np.median(errors)) if errors else None)}"
                     + f" | {_fmt(float(np.percentile(errors, 95)) if errors else None)}"
                     + f" | {false_det}/{no_wire} |")
    return "\n".join(lines) + "\n\nDetection rate in % (the paper's Table IX in brackets); errors over found wire images.\n"


CELL_COLUMNS = ("view", "session", "method", "images", "detection_rate", "paper_rate", "median_error_px",
                "p95_error_px", "no_wire", "false_detections", "unreadable")


def cells_csv_rows(cells: Sequence[CellScore]) -> list[dict[str, object]]:
    return [{"view": c.view, "session": "" if c.session is None else c.session, "method": c.method,
             "images": c.images, "detection_rate": round(c.detection_rate, 4),
             "paper_rate": "" if c.paper_rate is None else c.paper_rate,
             "median_error_px": "" if not c.errors_px else round(c.median_error, 4),
             "p95_error_px": "" if not c.errors_px else round(c.p95_error, 4),
             "no_wire": c.no_wire, "false_detections": c.false_detections, "unreadable": c.unreadable}
            for c in cells]
