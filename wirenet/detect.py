"""Running a detector over files and folders into a results CSV (what ``wirenet detect`` does).

Per file: decode to grey, pick the view (``--view``, else the ``LtoL``/``LtoR``/``RtoL``/``RtoR``
folder it lies in, else the paper's RtoR values), pick the camera (``--camera``, else the view's
camera from the paper), match the camera to the image size (scaled or refused), detect, write a row.
A file that cannot be used gets a row with ``error`` set; the run goes on.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Callable, Sequence

from tqdm.auto import tqdm

from wirenet import paper, reference
from wirenet.camera import CameraError, CameraModel
from wirenet.data import IMAGE_EXTENSIONS, DataError, ImageError, infer_view, iter_image_files, read_gray
from wirenet.detection import Detection
from wirenet.results import ResultsFile, format_row

__all__ = ["PRESETS", "DEFAULT_PRESET", "DEFAULT_VIEW", "RunSummary", "run_detect", "opencv_detector"]

#: Presets of the OpenCV reference engine: the paper's four methods.
PRESETS: tuple[str, ...] = paper.METHODS
#: The most accurate of the reference presets on the twin (see the README's table).
DEFAULT_PRESET = "fch"
#: The paper's per-view parameters used when neither ``--view`` nor the folder names a view.
DEFAULT_VIEW = "RtoR"


@dataclass
class RunSummary:
    files: int = 0
    skipped: int = 0
    found: int = 0
    errors: int = 0
    empty_folders: list[str] = field(default_factory=list)


Detector = Callable[[object, CameraModel, str], Detection]


def opencv_detector(preset: str) -> Detector:
    """The paper's pipeline (``wirenet.reference``) as a ``(image, camera, view) -> Detection`` callable."""
    if preset not in PRESETS:
        raise ValueError(f"--preset {preset!r}: the opencv engine has {', '.join(PRESETS)}")
    cache: dict[str, reference.ReferenceParams] = {}

    def detect(image, camera: CameraModel, view: str) -> Detection:
        params = cache.get(view)
        if params is None:
            params = cache[view] = reference.paper_params(preset, view)
        return reference.detect(image, camera, params)

    return detect


def run_detect(paths: Sequence[str | os.PathLike], *, out: str | os.PathLike, preset: str = DEFAULT_PRESET,
               camera: CameraModel | None = None, view: str | None = None, batch_size: int = 16,
               progress: bool = True, log: Callable[[str], None] = print,
               detector: Detector | None = None) -> RunSummary:
    """Detect the wire in every image under ``paths`` and append one row per file to ``out``.

    Args:
        paths: files and folders (searched recursively).
        out: the results CSV; rows already there are kept and their files skipped (resume).
        preset: one of :data:`PRESETS`.
        camera: the camera for every file; ``None`` takes the camera of each file's view.
        view: the view whose paper parameters to use for every file; ``None`` reads it from the folders.
        batch_size: rows are made durable every ``batch_size`` files.
        detector: overrides the engine (a callable ``(image, camera, view) -> Detection``).

    Raises:
        DataError: a path that does not exist, or no image file at all under ``paths``.
    """
    if view is not None and view not in paper.VIEWS:
        raise DataError(f"--view {view!r}: choose one of {', '.join(paper.VIEWS)}")
    detector = detector or opencv_detector(preset)
    summary = RunSummary()

    def note_empty(folder) -> None:
        summary.empty_folders.append(str(folder))
        log(f"warning: {folder}: no image files ({', '.join(sorted(e[1:] for e in IMAGE_EXTENSIONS))}) in this folder")

    files = list(iter_image_files(paths, on_empty_folder=note_empty))  # paths only, never pixels
    if not files:
        raise DataError(f"no image files under {', '.join(map(str, paths))}")
    cameras: dict[tuple[str, int, int], CameraModel] = {}
    with ResultsFile(out) as results:
        todo = [f for f in files if os.fspath(f) not in results.done]
        summary.skipped = len(files) - len(todo)
        if summary.skipped:
            log(f"resuming: {summary.skipped} of {len(files)} files already in {out}")
        batch: list[dict[str, str]] = []
        for file in tqdm(todo, disable=not progress, unit="img", desc="detect", dynamic_ncols=True):
            row = _detect_one(file, detector, preset, camera, view, cameras)
            summary.files += 1
            summary.errors += bool(row["error"])
            summary.found += row["found"] == "true"
            batch.append(row)
            if len(batch) >= batch_size:
                results.append(batch)
                batch = []
        results.append(batch)
    return summary


def _detect_one(file, detector: Detector, preset: str, camera: CameraModel | None, view: str | None,
                cameras: dict) -> dict[str, str]:
    path = os.fspath(file)
    file_view = view or infer_view(file) or DEFAULT_VIEW
    base = camera or CameraModel.preset(paper.VIEW_CAMERA[file_view])
    extra = {"view": file_view, "camera": base.name, "preset": preset}
    try:
        image = read_gray(file)
        height, width = image.shape
        extra.update(width=width, height=height)
        key = (base.name, width, height) if camera is None else (id(camera), width, height)
        matched = cameras.get(key)
        if matched is None:
            matched = cameras[key] = base.for_image(width, height)
        detection = detector(image, matched, file_view)
    except ImageError as exc:
        return format_row(path=path, error=str(exc), **extra)
    except CameraError as exc:
        return format_row(path=path, error=f"{path}: {exc}", **extra)
    except Exception as exc:  # one bad file never stops a batch of thousands
        return format_row(path=path, error=f"{path}: detection failed ({type(exc).__name__}: {exc})", **extra)
    return format_row(path=path, found=detection.found, x=detection.x, score=detection.score, **extra)
