"""Running a detector over files and folders into a results CSV (what ``wirenet detect`` does).

Per file: decode to grey, pick the view (``--view``, else the ``LtoL``/``LtoR``/``RtoL``/``RtoR``
folder it lies in, else the paper's RtoR values), pick the camera (``--camera``, else the view's
camera from the paper), match the camera to the image size (scaled or refused). Consecutive files
of one size, view and camera form a batch for the engine; its rows are made durable together.
A file that cannot be used gets a row with ``error`` set; the run goes on.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from tqdm.auto import tqdm

from wirenet import paper, reference
from wirenet.camera import CameraError, CameraModel
from wirenet.data import IMAGE_EXTENSIONS, DataError, ImageError, infer_view, iter_image_files, read_gray
from wirenet.detection import Detection
from wirenet.results import ResultsFile, format_row

__all__ = ["PRESETS", "ENGINES", "DEFAULT_PRESET", "DEFAULT_VIEW", "RunSummary", "Engine", "make_engine",
           "run_detect"]

#: ``wirenet`` is the project's own detector (:mod:`wirenet.plumb`); the others are the paper's.
PRESETS: tuple[str, ...] = ("wirenet",) + paper.METHODS
ENGINES: tuple[str, ...] = ("torch", "opencv")
DEFAULT_PRESET = "wirenet"
#: The paper's per-view parameters used when neither ``--view`` nor the folder names a view.
DEFAULT_VIEW = "RtoR"

#: ``(images of one size, their camera, their view) -> one Detection per image``
Engine = Callable[[list[np.ndarray], CameraModel, str], list[Detection]]


@dataclass
class RunSummary:
    files: int = 0
    skipped: int = 0
    found: int = 0
    errors: int = 0
    empty_folders: list[str] = field(default_factory=list)


def make_engine(preset: str, engine: str = "torch", *, device: str = "cpu") -> Engine:
    """The batched detector of ``preset`` on ``engine``.

    ``opencv`` runs :mod:`wirenet.reference` image by image (the paper's presets only);
    ``torch`` runs the plumb-line detector (``wirenet``) or the paper's pipeline in torch
    (:mod:`wirenet.pipeline`) on whole batches, on ``device``.
    """
    if preset not in PRESETS:
        raise ValueError(f"--preset {preset!r}: choose one of {', '.join(PRESETS)}")
    if engine not in ENGINES:
        raise ValueError(f"--engine {engine!r}: choose one of {', '.join(ENGINES)}")
    if engine == "opencv":
        if preset not in paper.METHODS:
            raise ValueError(f"--engine opencv runs the paper's presets ({', '.join(paper.METHODS)}); "
                             f"{preset!r} needs --engine torch")
        cache: dict[str, reference.ReferenceParams] = {}

        def run_opencv(images, camera, view):
            params = cache.get(view) or cache.setdefault(view, reference.paper_params(preset, view))
            return [reference.detect(image, camera, params) for image in images]

        return run_opencv
    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: CUDA is not available on this machine")
    if preset == "wirenet":
        from wirenet.plumb import detect_plumb

        def run_plumb(images, camera, view):
            return detect_plumb(torch.from_numpy(np.stack(images)).to(device), camera)

        return run_plumb
    try:
        from wirenet.pipeline import build_pipeline, detect_batch
    except ImportError:  # the torch pipeline of the paper's presets is not part of this build
        raise ValueError(f"--preset {preset} runs on --engine opencv; --engine torch runs the wirenet preset") from None

    pipelines: dict[tuple, object] = {}

    def run_pipeline(images, camera, view):
        key = (view, camera)
        if key not in pipelines:
            pipelines.clear()  # one camera and view at a time: keep one pipeline's buffers
            pipelines[key] = build_pipeline(preset, view, camera, device=device)
        return detect_batch(pipelines[key], np.stack(images))

    return run_pipeline


def run_detect(paths: Sequence[str | os.PathLike], *, out: str | os.PathLike, preset: str = DEFAULT_PRESET,
               engine: str = "torch", device: str = "cpu", camera: CameraModel | None = None,
               view: str | None = None, batch_size: int = 8, progress: bool = True,
               log: Callable[[str], None] = print, detector: Engine | None = None) -> RunSummary:
    """Detect the wire in every image under ``paths`` and append one row per file to ``out``.

    Args:
        paths: files and folders (searched recursively).
        out: the results CSV; rows already there are kept and their files skipped (resume).
        preset, engine, device: the detector (see :func:`make_engine`).
        camera: the camera for every file; ``None`` takes the camera of each file's view.
        view: the view whose paper parameters to use for every file; ``None`` reads it from the folders.
        batch_size: images per engine call; their rows are made durable together.
        detector: overrides the engine.

    Raises:
        DataError: a path that does not exist, or no image file at all under ``paths``.
    """
    if view is not None and view not in paper.VIEWS:
        raise DataError(f"--view {view!r}: choose one of {', '.join(paper.VIEWS)}")
    detector = detector or make_engine(preset, engine, device=device)
    summary = RunSummary()

    def note_empty(folder) -> None:
        summary.empty_folders.append(str(folder))
        log(f"warning: {folder}: no image files ({', '.join(sorted(e[1:] for e in IMAGE_EXTENSIONS))}) in this folder")

    files = list(iter_image_files(paths, on_empty_folder=note_empty))  # paths only, never pixels
    if not files:
        raise DataError(f"no image files under {', '.join(map(str, paths))}")
    cameras: dict[tuple, CameraModel] = {}
    with ResultsFile(out) as results:
        todo = [f for f in files if os.fspath(f) not in results.done]
        summary.skipped = len(files) - len(todo)
        if summary.skipped:
            log(f"resuming: {summary.skipped} of {len(files)} files already in {out}")
        pending: list[tuple[str, np.ndarray, dict]] = []  # one batch: same size, view and camera
        rows: dict[str, dict[str, str]] = {}
        order: list[str] = []

        def flush() -> None:
            if pending:
                _run_batch(pending, detector, rows)
                pending.clear()
            batch_rows = [rows.pop(p) for p in order]
            order.clear()
            results.append(batch_rows)
            for row in batch_rows:
                summary.files += 1
                summary.errors += bool(row["error"])
                summary.found += row["found"] == "true"

        for file in tqdm(todo, disable=not progress, unit="img", desc="detect", dynamic_ncols=True):
            path = os.fspath(file)
            file_view = view or infer_view(file) or DEFAULT_VIEW
            base = camera or CameraModel.preset(paper.VIEW_CAMERA[file_view])
            extra = {"view": file_view, "camera": base.name, "preset": preset}
            order.append(path)
            try:
                image = read_gray(file)
                height, width = image.shape
                extra.update(width=width, height=height)
                key = (base, width, height)
                matched = cameras.get(key) or cameras.setdefault(key, base.for_image(width, height))
            except ImageError as exc:
                rows[path] = format_row(path=path, error=str(exc), **extra)
            except CameraError as exc:
                rows[path] = format_row(path=path, error=f"{path}: {exc}", **extra)
            else:
                if pending and (pending[0][2]["camera_model"], pending[0][2]["view"]) != (matched, file_view):
                    _run_batch(pending, detector, rows)  # another size, camera or view: its own engine call
                    pending.clear()
                pending.append((path, image, dict(extra, camera_model=matched)))
            if len(order) >= batch_size:
                flush()
        flush()
    return summary


def _run_batch(pending, detector: Engine, rows: dict) -> None:
    images = [image for _, image, _ in pending]
    meta = pending[0][2]
    try:
        detections = detector(images, meta["camera_model"], meta["view"])
    except Exception as exc:  # a failure of the engine on one batch: error rows, the run goes on
        for path, _, extra in pending:
            info = {k: v for k, v in extra.items() if k != "camera_model"}
            rows[path] = format_row(path=path, error=f"{path}: detection failed ({type(exc).__name__}: {exc})",
                                    **info)
        return
    for (path, _, extra), detection in zip(pending, detections):
        info = {k: v for k, v in extra.items() if k != "camera_model"}
        rows[path] = format_row(path=path, found=detection.found, x=detection.x, score=detection.score, **info)
