"""A report of one or more ``wirenet detect`` runs: what ``wirenet report`` writes.

The report holds, in this order:

1. the inputs: each results file with its rows, methods, found and unreadable counts, and how many
   rows a label was found for;
2. with labels, the Table IX-style table of :func:`wirenet.metrics.table_ix_markdown` (the same
   numbers as ``wirenet evaluate``) and the per-cell numbers of :func:`wirenet.metrics.cells_csv_rows`;
   without labels, the found rate per view x session x method;
3. plots (with matplotlib): the rate per view x session cell for each method (the paper's Table IX
   rates as black marks), the distribution of ``|error|`` in px (with labels), and x along each
   sequence, one panel per session and view, files in name order, labels as a grey line;
4. the rows whose ``error`` is set (unreadable files, failed batches);
5. with labels, the worst images of each method: the largest ``|error|`` among wrong picks, the
   misses (a wire, nothing found) and the false detections (no wire, something found), listed,
   and the first few drawn as overlays (:mod:`wirenet.overlay`) when their image files can be read.

``.html`` gives one self-contained file (images as base64 data URIs); ``.md`` gives Markdown with its
images in a ``<name>_files`` folder beside it. Rows are read as they stand in the CSVs (12,980 rows
is a few MB of memory); images are decoded one at a time, only for the overlays.

Example:
    >>> import tempfile, os
    >>> folder = tempfile.mkdtemp()
    >>> results = os.path.join(folder, "r.csv")
    >>> with open(results, "w") as handle:
    ...     _ = handle.write("path,found,x,score,error,view,preset\\nsession1/RtoR/0.jpg,true,10.5,3,,RtoR,gch\\n")
    >>> out = write_report([results], out=os.path.join(folder, "report.md"), overlays=0)
    >>> "| RtoR | gch | 100.0" in out.read_text()
    True
"""

from __future__ import annotations

import base64
import csv
import html
import io
import math
import os
import re
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wirenet import metrics, paper
from wirenet.data import infer_session, infer_view

__all__ = ["PLOT_HINT", "ReportError", "split_inputs", "write_report"]

#: What the report says when matplotlib is missing (the ``plot`` extra of pyproject.toml).
PLOT_HINT = "pip install 'wirenet[plot]' (or pip install matplotlib)"
_LABEL_COLUMNS = {"file", "x"}


class ReportError(ValueError):
    """Inputs that cannot make a report; the message names the file and why."""


@dataclass
class _Record:
    """One results row, classified against its label as :func:`wirenet.metrics.score_cells` scores it."""

    path: str
    source: int  # index of its results file
    method: str
    view: str
    session: int | None
    found: bool
    x: float | None
    score: float | None
    error: str
    camera: str
    label: metrics.Label | None
    status: str  # right, wrong, miss, false, none (no wire, none found), unlabelled
    abs_error: float | None

    @property
    def key(self) -> str:
        """The file's identity across methods: the label's file, else the path."""
        return self.label.file if self.label is not None else self.path


def _header(path: Path) -> list[str]:
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            return next(csv.reader(handle), [])
    except OSError as exc:
        raise ReportError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ReportError(f"{path}: not a UTF-8 CSV file") from None


def split_inputs(files: Sequence[str | os.PathLike], labels: str | os.PathLike | None = None
                 ) -> tuple[list[Path], Path | None]:
    """Tell results CSVs from the labels CSV by their header.

    A CSV with a ``path`` column is a results file (contract 3); one with ``file`` and ``x`` and
    no ``path`` is the labels file (contract 4), wherever it stands in ``files``. At most one
    labels file, given there or as ``labels``.

    Example:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp()
        >>> for name, head in (("r.csv", "path,found,x,score,error"), ("l.csv", "file,x")):
        ...     _ = open(os.path.join(d, name), "w").write(head + "\\n")
        >>> results, labels = split_inputs([os.path.join(d, "l.csv"), os.path.join(d, "r.csv")])
        >>> [p.name for p in results], labels.name
        (['r.csv'], 'l.csv')
    """
    results: list[Path] = []
    found_labels: list[Path] = [Path(labels)] if labels is not None else []
    for file in files:
        path = Path(file)
        if not path.is_file():
            raise ReportError(f"{path}: no such file")
        columns = set(_header(path))
        if "path" in columns:
            results.append(path)
        elif _LABEL_COLUMNS <= columns:
            found_labels.append(path)
        else:
            raise ReportError(f"{path}: neither a results file (needs a 'path' column) nor a labels file "
                              f"(needs 'file' and 'x'); its columns are {', '.join(sorted(columns)) or 'none'}")
    if len(found_labels) > 1:
        raise ReportError(f"more than one labels file: {', '.join(map(str, found_labels))}")
    if not results:
        raise ReportError("no results CSV (a file with a 'path' column, as wirenet detect writes) among "
                          + ", ".join(map(str, files)))
    label_file = found_labels[0] if found_labels else None
    if label_file is not None and not label_file.is_file():
        raise ReportError(f"{label_file}: no such file")
    return results, label_file


def _float(text: str | None) -> float | None:
    try:
        value = float(text) if text not in (None, "") else None
    except ValueError:
        return None
    return value if value is not None and math.isfinite(value) else None


def _label_tilts(labels_file: Path) -> dict[str, float]:
    """The optional ``tilt`` column of a labels file (the twin writes one), keyed by ``file``."""
    with open(labels_file, newline="", encoding="utf-8") as handle:
        reader = csv.DictReader(handle)
        if "tilt" not in (reader.fieldnames or ()):
            return {}
        return {row["file"]: value for row in reader if (value := _float(row.get("tilt"))) is not None}


def _load(results: Sequence[Path], labels_file: Path | None):
    labels = metrics.load_labels(labels_file) if labels_file is not None else None
    pairs: list[tuple[dict[str, str], metrics.Label | None]] = []
    records: list[_Record] = []
    counts = []
    for index, file in enumerate(results):
        rows = metrics.load_results(file)
        file_pairs = (metrics.match_labels(rows, labels, labels_root=labels_file.parent) if labels is not None
                      else [(row, None) for row in rows])
        pairs += file_pairs
        counts.append(len(rows))
        for row, label in file_pairs:
            records.append(_classify(row, label, index))
    return pairs, records, counts


def _classify(row: dict[str, str], label: metrics.Label | None, source: int) -> _Record:
    # The same rules as metrics.score_cells: an unreadable file is "not found"; right within 3 px at 4000 px.
    error = row.get("error") or ""
    found = str(row.get("found", "")).strip().lower() == "true" and not error
    x = _float(row.get("x")) if found else None
    view = (label.view if label is not None else None) or row.get("view") or infer_view(row["path"]) or "?"
    session = label.session if label is not None and label.session is not None else infer_session(row["path"])
    method = row.get("preset") or row.get("method") or "?"
    abs_error = None
    if label is None:
        status = "unlabelled"
    elif label.x is None:
        status = "false" if found else "none"
    elif found and x is not None:
        width = label.width or (int(_float(row.get("width")) or 0)) or paper.PAPER_IMAGE_SIZE[0]
        abs_error = abs(x - label.x)
        status = "right" if abs_error <= metrics.TOLERANCE_PX_AT_4000 * width / paper.PAPER_IMAGE_SIZE[0] else "wrong"
    else:
        status = "miss"
    return _Record(path=row["path"], source=source, method=method, view=view, session=session, found=found, x=x,
                   score=_float(row.get("score")), error=error, camera=row.get("camera") or "", label=label,
                   status=status, abs_error=abs_error)


def _method_key(method: str) -> tuple[int, str]:
    order = ("wirenet",) + paper.METHODS
    return (order.index(method) if method in order else len(order), method)


def _view_key(view: str) -> tuple[int, str]:
    return (paper.VIEWS.index(view) if view in paper.VIEWS else len(paper.VIEWS), view)


def _natural(text: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def _fmt(value: float | None, digits: int = 2) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _found_table_markdown(records: Sequence[_Record]) -> str:
    """Found rate in % per view x method (rows) and session (columns), for results without labels."""
    cells: dict[tuple[str, str], dict[int | None, list[int]]] = defaultdict(lambda: defaultdict(lambda: [0, 0, 0]))
    for r in records:
        cell = cells[(r.view, r.method)][r.session]
        cell[0] += 1
        cell[1] += r.found
        cell[2] += bool(r.error)
    sessions = sorted({s for by in cells.values() for s in by}, key=lambda s: (s is None, s or 0))
    head = "| view | method | " + " | ".join(f"session {s}" if s is not None else "no session" for s in sessions)
    lines = [head + " | images | unreadable |", "|" + "---|" * (len(sessions) + 4)]
    for view, method in sorted(cells, key=lambda k: (_view_key(k[0]), _method_key(k[1]))):
        by = cells[(view, method)]
        cols = [_fmt(100.0 * by[s][1] / by[s][0], 1) if s in by else "" for s in sessions]
        lines.append(f"| {view} | {method} | " + " | ".join(cols)
                     + f" | {sum(c[0] for c in by.values())} | {sum(c[2] for c in by.values())} |")
    return "\n".join(lines) + "\n\nFound rate in % (no labels: right or wrong cannot be told).\n"


# ----------------------------------------------------------------------------------------------- plots
def _matplotlib():
    """``(Figure, FigureCanvasAgg)``, or ``None`` without matplotlib; no pyplot, so no global backend is set."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        return None
    return Figure, FigureCanvasAgg


def _png(fig, canvas_class) -> bytes:
    canvas_class(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=90, bbox_inches="tight")
    return buffer.getvalue()


def _plot_rates(records: Sequence[_Record], labelled: bool, mpl) -> bytes:
    Figure, Canvas = mpl
    methods = sorted({r.method for r in records}, key=_method_key)
    cells = sorted({(r.view, r.session) for r in records},
                   key=lambda c: (_view_key(c[0]), c[1] is None, c[1] or 0))
    tally: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])
    for r in records:
        good = r.status in ("right", "none") if labelled else r.found
        t = tally[(r.view, r.session, r.method)]
        t[0] += 1
        t[1] += bool(good)
    fig = Figure(figsize=(max(6.0, 0.55 * len(cells) * max(1, len(methods)) ** 0.5 + 2), 3.6))
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(methods))
    centres = np.arange(len(cells))
    marked = False
    for i, method in enumerate(methods):
        rates = [100.0 * tally[(v, s, method)][1] / tally[(v, s, method)][0] if tally[(v, s, method)][0] else np.nan
                 for v, s in cells]
        xs = centres - 0.4 + width * (i + 0.5)
        ax.bar(xs, rates, width=width, label=method)
        table = paper.TABLE_IX
        marks = [table.get(v, {}).get(method, (None,) * 4)[s - 1] if s in paper.SESSIONS else None for v, s in cells]
        if labelled and any(m is not None for m in marks):
            ax.plot(xs, [np.nan if m is None else m for m in marks], "k_", markersize=max(4, 40 * width),
                    label=None if marked else "paper (Table IX)")
            marked = True
    ax.set_xticks(centres, [f"{v}\ns{s}" if s is not None else v for v, s in cells], fontsize=7)
    ax.set_ylim(0, 122)  # headroom for the legend above 100 %
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("detection rate %" if labelled else "found %")
    ax.set_title("detection rate per view and session" + (" (black: the paper's Table IX)" if marked else "")
                 + ("" if labelled else " (no labels: found, right or wrong)"), fontsize=9)
    ax.legend(fontsize=7, ncol=len(methods) + 1, loc="upper right")
    return _png(fig, Canvas)


def _plot_errors(records: Sequence[_Record], mpl) -> bytes | None:
    Figure, Canvas = mpl
    by_method: dict[str, list[float]] = defaultdict(list)
    for r in records:
        if r.abs_error is not None:
            by_method[r.method].append(r.abs_error)
    if not by_method:
        return None
    fig = Figure(figsize=(7, 3.4))
    ax = fig.add_subplot()
    values = np.concatenate([np.asarray(v) for v in by_method.values()])
    low = max(1e-3, float(values[values > 0].min()) if (values > 0).any() else 1e-3)
    bins = np.logspace(np.log10(low), np.log10(max(values.max(), low * 10)), 50)
    for method in sorted(by_method, key=_method_key):
        errors = np.clip(np.asarray(by_method[method]), low, None)  # exact hits (0) in the first bin
        ax.hist(errors, bins=bins, histtype="step", linewidth=1.5, label=f"{method} ({len(errors)})")
    widths = [r.label.width for r in records if r.label is not None and r.label.width]
    width = float(np.median(widths)) if widths else paper.PAPER_IMAGE_SIZE[0]
    tolerance = metrics.TOLERANCE_PX_AT_4000 * width / paper.PAPER_IMAGE_SIZE[0]
    ax.axvline(tolerance, color="k", linestyle="--", linewidth=1, label=f"tolerance {tolerance:g} px")
    ax.set_xscale("log")
    ax.set_xlabel("|x - label| px (found wire images)")
    ax.set_ylabel("images")
    ax.legend(fontsize=7)
    ax.set_title("distribution of the localisation error", fontsize=9)
    return _png(fig, Canvas)


def _plot_sequences(records: Sequence[_Record], mpl) -> bytes:
    Figure, Canvas = mpl
    panels = sorted({(r.session, r.view) for r in records}, key=lambda p: (p[0] is None, p[0] or 0, _view_key(p[1])))
    sessions = sorted({s for s, _ in panels}, key=lambda s: (s is None, s or 0))
    views = sorted({v for _, v in panels}, key=_view_key)
    methods = sorted({r.method for r in records}, key=_method_key)
    fig = Figure(figsize=(3.2 * len(views) + 0.6, 2.2 * len(sessions) + 0.6))
    grid = {}
    for i, s in enumerate(sessions):
        for j, v in enumerate(views):
            grid[(s, v)] = fig.add_subplot(len(sessions), len(views), i * len(views) + j + 1)
    by_panel: dict[tuple, list[_Record]] = defaultdict(list)
    for r in records:
        by_panel[(r.session, r.view)].append(r)
    colours = {m: f"C{i}" for i, m in enumerate(methods)}
    for (s, v), rows in by_panel.items():
        ax = grid[(s, v)]
        order = {key: i for i, key in enumerate(sorted({r.key for r in rows}, key=_natural))}
        labelled = {}
        for r in rows:
            if r.label is not None:
                labelled[order[r.key]] = r.label.x
        if labelled:
            idx = sorted(labelled)
            ax.plot(idx, [np.nan if labelled[i] is None else labelled[i] for i in idx], color="0.5", linewidth=2.5,
                    alpha=0.6, label="label", zorder=1)
        for method in methods:
            mine = [r for r in rows if r.method == method]
            hit = [(order[r.key], r.x) for r in mine if r.found and r.x is not None]
            miss = [order[r.key] for r in mine if not r.found]
            if hit:
                ax.plot(*zip(*hit), ".", color=colours[method], markersize=3, label=method, zorder=2)
            if miss:  # not found: ticks along the bottom of the panel
                ax.plot(miss, [0.02] * len(miss), "|", color=colours[method], markersize=4,
                        transform=ax.get_xaxis_transform(), zorder=2)
        ax.set_title(f"session {s} {v}" if s is not None else v, fontsize=8)
        ax.tick_params(labelsize=6)
    first = grid[(sessions[0], views[0])]
    handles, names = [], []
    for ax in grid.values():
        for h, n in zip(*ax.get_legend_handles_labels()):
            if n not in names:
                handles.append(h)
                names.append(n)
    first.legend(handles, names, fontsize=6, loc="best")
    fig.suptitle("x at the middle row along each sequence (files in name order; ticks at the bottom: not found)",
                 fontsize=9)
    fig.tight_layout()
    return _png(fig, Canvas)


# ----------------------------------------------------------------------------------------------- worst images
def _worst(records: Sequence[_Record], per_method: int) -> dict[str, list[_Record]]:
    """Per category, the worst ``per_method`` rows of each method, methods in order."""
    out: dict[str, list[_Record]] = {"wrong": [], "miss": [], "false": []}
    methods = sorted({r.method for r in records}, key=_method_key)
    for method in methods:
        mine = [r for r in records if r.method == method]
        out["wrong"] += sorted((r for r in mine if r.status == "wrong"), key=lambda r: -r.abs_error)[:per_method]
        out["miss"] += sorted((r for r in mine if r.status == "miss"),
                              key=lambda r: (bool(r.error), _natural(r.key)))[:per_method]
        out["false"] += sorted((r for r in mine if r.status == "false"),
                               key=lambda r: -(r.score or 0.0))[:per_method]
    return out


def _overlay_order(worst: dict[str, list[_Record]], count: int) -> list[_Record]:
    """Up to ``count`` rows to draw: round robin over categories and methods, the worst of each first."""
    queues = []
    for category in ("wrong", "miss", "false"):
        by_method: dict[str, list[_Record]] = defaultdict(list)
        for r in worst[category]:
            if not r.error:  # an unreadable file has nothing to draw
                by_method[r.method].append(r)
        queues += list(by_method.values())
    chosen: list[_Record] = []
    depth = 0
    while len(chosen) < count and any(depth < len(q) for q in queues):
        for q in queues:
            if depth < len(q) and len(chosen) < count:
                chosen.append(q[depth])
        depth += 1
    return chosen


def _image_path(record: _Record, results: Sequence[Path], labels_file: Path | None) -> Path | None:
    candidates = [Path(record.path), results[record.source].parent / record.path]
    if labels_file is not None and record.label is not None:
        candidates.append(labels_file.parent / record.label.file)
    return next((c for c in candidates if c.is_file()), None)


def _overlay_bytes(record: _Record, path: Path, camera, tilts: dict[str, float]) -> tuple[bytes | None, str]:
    """The JPEG bytes of the record's overlay, or ``None`` and why not."""
    import cv2

    from wirenet.camera import CameraError, CameraModel
    from wirenet.data import ImageError, read_gray
    from wirenet.detection import Detection
    from wirenet.overlay import OverlayError, render_overlay

    try:
        image = read_gray(path)
        if camera is None:
            name = record.camera.upper() if record.camera.upper() in paper.CAMERAS_TABLE_II else None
            name = name or paper.VIEW_CAMERA.get(record.view)
            if name is None:
                return None, f"{path}: no camera for view {record.view!r} (pass --camera)"
            camera = CameraModel.preset(name)
        preset = record.method if record.method in ("wirenet",) + paper.METHODS else "wirenet"
        detection = Detection(record.found, record.x, record.score or 0.0) if record.found and record.x is not None \
            else Detection.none(record.score or 0.0)
        label = record.label
        tilt = tilts.get(label.file, 0.0) if label is not None else 0.0
        picture = render_overlay(image, camera=camera, detection=detection, preset=preset,
                                 view=record.view if record.view in paper.VIEWS else None,
                                 label_x=None if label is None else label.x, label_tilt=tilt, title=record.path)
    except (ImageError, OverlayError, CameraError) as exc:
        return None, str(exc) if str(path) in str(exc) else f"{path}: {exc}"
    ok, encoded = cv2.imencode(".jpg", picture, [cv2.IMWRITE_JPEG_QUALITY, 85, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                                 cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
    return (encoded.tobytes(), "") if ok else (None, f"{path}: could not encode the overlay")


# ----------------------------------------------------------------------------------------------- output
class _Writer:
    """Collects the report's blocks and writes them as HTML (images embedded) or Markdown (images beside)."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.html = out.suffix.lower() in (".html", ".htm")
        if not self.html and out.suffix.lower() not in (".md", ".markdown"):
            raise ReportError(f"{out}: the report is .html or .md, got {out.suffix or 'no extension'}")
        self.blocks: list[str] = []
        self.files: dict[str, bytes] = {}
        self.assets = out.with_name(out.stem + "_files")

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(f"<h{level}>{html.escape(text)}</h{level}>" if self.html else "#" * level + " " + text)

    def para(self, text: str) -> None:
        self.blocks.append(f"<p>{html.escape(text)}</p>" if self.html else text)

    def table(self, head: Sequence[str], rows: Sequence[Sequence[object]], *, css: str = "") -> None:
        cells = [[str(c) for c in row] for row in rows]
        if self.html:
            out = [f'<table class="{css}"><thead><tr>' + "".join(f"<th>{html.escape(h)}</th>" for h in head)
                   + "</tr></thead><tbody>"]
            out += ["<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in cells]
            self.blocks.append("\n".join(out) + "</tbody></table>")
        else:
            def esc(c: str) -> str:
                return c.replace("|", "\\|").replace("\n", " ")

            lines = ["| " + " | ".join(map(esc, head)) + " |", "|" + "---|" * len(head)]
            lines += ["| " + " | ".join(map(esc, row)) + " |" for row in cells]
            self.blocks.append("\n".join(lines))

    def markdown_table(self, text: str, *, css: str = "") -> None:
        """A Markdown pipe table (and the lines after it) as written by wirenet.metrics."""
        if not self.html:
            self.blocks.append(text.strip())
            return
        lines = text.strip().splitlines()
        rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in lines if line.startswith("|")]
        self.table(rows[0], [r for r in rows[2:]], css=css)
        rest = [line for line in lines if line.strip() and not line.startswith("|")]
        for line in rest:
            self.para(line)

    def image(self, name: str, data: bytes, alt: str, mime: str = "image/png") -> None:
        if self.html:
            encoded = base64.b64encode(data).decode("ascii")
            self.blocks.append(f'<figure><img alt="{html.escape(alt, quote=True)}" src="data:{mime};base64,{encoded}">'
                               f"<figcaption>{html.escape(alt)}</figcaption></figure>")
        else:
            self.files[name] = data
            self.blocks.append(f"![{alt.replace(']', ')')}]({self.assets.name}/{name})")

    def details(self, summary: str, build: Callable[[], None]) -> None:
        if self.html:
            self.blocks.append(f"<details><summary>{html.escape(summary)}</summary>")
        else:
            self.para(f"**{summary}**")
        build()
        if self.html:
            self.blocks.append("</details>")

    def write(self, title: str) -> None:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        if self.html:
            text = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\">"
                    f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
                    f"<h1>{html.escape(title)}</h1>\n" + "\n".join(self.blocks) + "\n</body></html>\n")
        else:
            text = f"# {title}\n\n" + "\n\n".join(self.blocks) + "\n"
            if self.files:
                self.assets.mkdir(parents=True, exist_ok=True)
                for name, data in self.files.items():
                    (self.assets / name).write_bytes(data)
        tmp = self.out.with_name(self.out.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, self.out)  # a reader never sees half a report


_CSS = """body{font-family:system-ui,sans-serif;margin:1.5em;max-width:1300px}
table{border-collapse:collapse;font-size:0.85em;margin:0.6em 0}
th,td{border:1px solid #ccc;padding:2px 6px;text-align:right}th{background:#eee}
td:first-child,td:nth-child(2){text-align:left}table.rows td{text-align:left}
img{max-width:100%}figure{margin:0.8em 0}figcaption{font-size:0.8em;color:#555}"""


def write_report(files: Sequence[str | os.PathLike], *, out: str | os.PathLike,
                 labels: str | os.PathLike | None = None, overlays: int = 12, worst: int = 10,
                 camera=None, title: str | None = None, max_error_rows: int = 500,
                 log: Callable[[str], None] | None = None) -> Path:
    """Write the report of results CSVs (and a labels CSV) to ``out`` (``.html`` or ``.md``).

    Args:
        files: results CSVs of ``wirenet detect``; a labels CSV among them is recognised by its
            header (see :func:`split_inputs`).
        out: the report file; ``.html`` embeds its images, ``.md`` writes them to ``<stem>_files/``.
        labels: the labels CSV, if not among ``files``.
        overlays: how many worst images to draw (0: none); images that cannot be read are listed with why.
        worst: how many rows per method in each worst-images list.
        camera: a :class:`~wirenet.camera.CameraModel` for every overlay; ``None`` takes each
            row's ``camera`` column (``C1``-``C4``), else its view's camera.
        title: the report's title.
        max_error_rows: list at most this many error rows (the count is always given).
        log: called with progress notes.

    Returns:
        ``out`` as a :class:`~pathlib.Path`.

    Raises:
        ReportError: unusable inputs or output (the message names the file).
    """
    start = time.perf_counter()
    out = Path(out)
    writer = _Writer(out)
    results, labels_file = split_inputs(files, labels)
    try:
        pairs, records, counts = _load(results, labels_file)
    except ValueError as exc:
        raise ReportError(str(exc)) from None
    labelled = labels_file is not None
    title = title or f"wirenet report: {', '.join(p.name for p in results)}"

    # ---- inputs
    writer.heading("Inputs")
    summary_rows = []
    for index, (file, count) in enumerate(zip(results, counts)):
        mine = [r for r in records if r.source == index]
        methods = ", ".join(sorted({r.method for r in mine}, key=_method_key))
        summary_rows.append([str(file), count, methods, sum(r.found for r in mine), sum(bool(r.error) for r in mine),
                             sum(r.label is not None for r in mine) if labelled else "–"])
    writer.table(["results file", "rows", "methods", "found", "unreadable", "with label"], summary_rows)
    writer.para(f"labels: {labels_file}" if labelled else
                "no labels file: found rates only (give a labels CSV with the columns file,x for detection rates, "
                "errors and the worst images)")
    unmatched = sum(r.label is None for r in records) if labelled else 0
    if unmatched:
        writer.para(f"{unmatched} result rows had no label and are left out of the scores.")

    # ---- the table
    if labelled:
        cells = metrics.score_cells(pairs)
        writer.heading("Detection rate (Table IX layout)")
        writer.markdown_table(metrics.table_ix_markdown(cells), css="table-ix")
        rows = metrics.cells_csv_rows(cells)
        writer.details("per cell", lambda: writer.table(list(metrics.CELL_COLUMNS),
                                                         [[row[c] for c in metrics.CELL_COLUMNS] for row in rows]))
    else:
        writer.heading("Found rate")
        writer.markdown_table(_found_table_markdown(records), css="table-ix")

    # ---- plots
    writer.heading("Plots")
    mpl = _matplotlib()
    if mpl is None:
        writer.para(f"plots need matplotlib, which is not installed: {PLOT_HINT}")
    elif records:
        writer.image("rates.png", _plot_rates(records, labelled, mpl),
                     "detection rate per view and session, per method" if labelled else "found rate per cell")
        if labelled:
            errors = _plot_errors(records, mpl)
            if errors is not None:
                writer.image("errors.png", errors, "distribution of |error| in px over found wire images (log scale)")
        writer.image("sequences.png", _plot_sequences(records, mpl), "x along each sequence")
    if log:
        log(f"tables and plots in {time.perf_counter() - start:.1f} s")

    # ---- error rows
    error_rows = [r for r in records if r.error]
    writer.heading(f"Error rows ({len(error_rows)})")
    if error_rows:
        writer.table(["method", "path", "error"], [[r.method, r.path, r.error] for r in error_rows[:max_error_rows]],
                     css="rows")
        if len(error_rows) > max_error_rows:
            writer.para(f"... and {len(error_rows) - max_error_rows} more (see the results CSVs).")
    else:
        writer.para("none: every file was read and detected.")

    # ---- worst images
    if labelled:
        lists = _worst(records, worst)
        captions = {"wrong": "Largest |error| (found, but off by more than the tolerance)",
                    "miss": "Misses (a wire, nothing found)", "false": "False detections (no wire, something found)"}
        writer.heading("Worst images")
        for category in ("wrong", "miss", "false"):
            writer.heading(f"{captions[category]}: {sum(r.status == category for r in records)}", 3)
            if lists[category]:
                writer.table(["method", "view", "session", "path", "x", "label x", "|error| px", "score", "error"],
                             [[r.method, r.view, "" if r.session is None else r.session, r.path, _fmt(r.x),
                               _fmt(r.label.x if r.label else None), _fmt(r.abs_error), _fmt(r.score, 3), r.error]
                              for r in lists[category]], css="rows")
            else:
                writer.para("none.")
        chosen = _overlay_order(lists, overlays)
        if chosen:
            writer.heading("Overlays", 3)
            writer.para("red: the detection, cyan: the label (x = const in the undistorted frame, drawn through the "
                        "camera's distortion); right: the raw pixels around the wire, magnified; below: the "
                        "averaging head's evidence along x, the densest window shaded.")
            from wirenet.overlay import overlay_name

            problems = []
            tilts = _label_tilts(labels_file)
            for number, record in enumerate(chosen):
                path = _image_path(record, results, labels_file)
                if path is None:
                    problems.append(f"{record.path}: image file not found here")
                    continue
                data, why = _overlay_bytes(record, path, camera, tilts)
                if data is None:
                    problems.append(why)
                    continue
                caption = (f"{record.method} {captions[record.status].split(' (')[0].lower()}: {record.path} "
                           f"(x {_fmt(record.x)}, label {_fmt(record.label.x if record.label else None)})")
                writer.image(f"{number:03d}-" + overlay_name(path, preset=record.method), data, caption,
                             mime="image/jpeg")
            if problems:
                writer.para(f"{len(problems)} overlay(s) not drawn:")
                writer.table(["why"], [[p] for p in problems], css="rows")
    writer.para(f"written by wirenet report in {time.perf_counter() - start:.1f} s from {len(records)} rows.")
    try:
        writer.write(title)
    except OSError as exc:
        raise ReportError(f"{out}: cannot write the report ({exc.strerror or exc})") from None
    return out
