"""Running a detector over files and folders into a results CSV (what ``wirenet detect`` does).

Per file: decode to grey, pick the view (``--view``, else the ``LtoL``/``LtoR``/``RtoL``/``RtoR``
folder it lies in, else the paper's RtoR values), pick the camera (``--camera``, else the view's
camera from the paper), match the camera to the image size (scaled or refused). Consecutive files
of one size, view and camera form a batch for the engine; its rows are made durable together.
A file that cannot be used gets a row with ``error`` set; the run goes on. The default detector
carries a sequence prior across the numbered frames of a folder (:mod:`wirenet.track`).

Files are decoded in ``torch.utils.data`` worker processes while the engine runs, in the order of
the file list; an engine may also do its first steps there (the plumb detector's row blocks,
16x less data to hand over, and on CPU its detection of each frame on its own, so that both
cores detect). About a batch of decoded images is in flight, so memory does not grow with the
dataset. A worker that dies (a decoder crash) is replaced; the file it was on gets an error row.
"""

from __future__ import annotations

import os
import signal
import threading
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset
from tqdm.auto import tqdm

from wirenet import paper, reference
from wirenet.camera import CameraError, CameraModel
from wirenet.data import IMAGE_EXTENSIONS, DataError, ImageError, infer_view, iter_image_files, read_gray
from wirenet.detection import Detection
from wirenet.results import ResultsFile, format_row

__all__ = ["PRESETS", "ENGINES", "DEFAULT_PRESET", "DEFAULT_VIEW", "RunSummary", "Engine", "make_engine",
           "run_detect", "default_workers"]

#: ``wirenet`` is the project's own detector (:mod:`wirenet.plumb`); the others are the paper's.
PRESETS: tuple[str, ...] = ("wirenet",) + paper.METHODS
ENGINES: tuple[str, ...] = ("torch", "opencv")
DEFAULT_PRESET = "wirenet"
#: The paper's per-view parameters used when neither ``--view`` nor the folder names a view.
DEFAULT_VIEW = "RtoR"

#: ``(images of one size, their camera, their view) -> one Detection per image``. The images are
#: ``(H, W)`` uint8 arrays, or, for an engine with a ``prepare(image: (H, W) uint8 tensor, camera)``
#: method, what ``prepare`` made of each image in the decode workers (``camera``: the file's
#: camera before it is matched to the image's size).
Engine = Callable[[list, CameraModel, str], list[Detection]]


@dataclass
class RunSummary:
    files: int = 0
    skipped: int = 0
    found: int = 0
    errors: int = 0
    overlays: int = 0
    empty_folders: list[str] = field(default_factory=list)
    ran: bool = True  # False: not run, in a decode worker importing the main script (see run_detect)


def make_engine(preset: str, engine: str = "torch", *, device: str = "cpu",
                params: str | os.PathLike | None = None, track: bool = True, segments: str = "opencv",
                plumb=None) -> Engine:
    """The batched detector of ``preset`` on ``engine``.

    ``opencv`` runs :mod:`wirenet.reference` image by image (the paper's presets only);
    ``torch`` runs the plumb-line detector (``wirenet``) or the paper's pipeline in torch
    (:mod:`wirenet.pipeline`) on whole batches, on ``device``. ``params``, a file from
    ``wirenet learn``, runs its learnt pipeline instead (:func:`wirenet.learn.params_engine`;
    torch only, ``preset`` unused). ``track``: the plumb-line detector's sequence prior
    (:mod:`wirenet.track`). ``segments``: the torch pipeline's lines stage for the paper's
    presets (:data:`wirenet.pipeline.SEGMENTS`; ``"opencv"`` gives the reference's answer).
    ``plumb``: the plumb-line detector's settings (:class:`wirenet.plumb.PlumbParams`; the
    defaults where None), for the ``wirenet`` preset only.
    """
    if plumb is not None and (params is not None or preset != "wirenet"):
        raise ValueError("--plumb sets the wirenet preset's detector; it does not go with "
                         + ("--params" if params is not None else f"--preset {preset}"))
    if params is not None:
        if engine != "torch":
            raise ValueError(f"--params runs on --engine torch, not {engine!r}")
        from wirenet.learn import params_engine

        return params_engine(params, device=device)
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
    if segments not in ("opencv", "tensor"):
        raise ValueError(f"--segments {segments!r}: choose opencv or tensor")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: CUDA is not available on this machine")
    if preset == "wirenet":
        return PlumbEngine(device, track=track, params=plumb)
    try:
        from wirenet.pipeline import build_pipeline, detect_batch
    except ImportError:  # the torch pipeline of the paper's presets is not part of this build
        raise ValueError(f"--preset {preset} runs on --engine opencv; --engine torch runs the wirenet preset") from None

    pipelines: dict[tuple, object] = {}

    def run_pipeline(images, camera, view):
        key = (view, camera)
        if key not in pipelines:
            pipelines.clear()  # one camera and view at a time: keep one pipeline's buffers
            pipelines[key] = build_pipeline(preset, view, camera, device=device, segments=segments)
        return detect_batch(pipelines[key], np.stack(images))

    return run_pipeline


@dataclass(frozen=True)
class _FrameAlone:
    """What :meth:`PlumbEngine.prepare` found in one frame on its own, in a decode worker."""

    camera: CameraModel  # the camera matched to the frame: the call must be given the same
    votes_only: bool  # the sequence prior's order: the second look left to the call, made ahead in ``look``
    first: Detection  # the votes (votes_only) or the whole detector
    look: Detection | None  # the second look, where votes_only and the votes found nothing


class PlumbEngine:
    """The plumb-line detector as an engine whose row blocks are made in the decode workers.

    ``prepare`` (in a worker) averages the rows in blocks, :func:`wirenet.plumb.row_blocks`, and
    on CPU, given the file's camera, detects the wire in that frame on its own; calling the engine
    takes those answers (the detector gives each frame the same bits in a batch or alone) or runs
    :func:`wirenet.plumb.plumb_line_from_blocks` on the batch. With the sequence prior (``track``,
    :mod:`wirenet.track`) the workers find the votes' line and, where there is none, make the
    second look ahead, and the call, in file order, first looks near the last frames' wire: a frame
    without a wire, a few frames after one, is looked at again within a few pixels of it, and
    only where that finds nothing is the second look's answer taken. The answers are bit-identical
    to :func:`wirenet.plumb.detect_plumb` on the whole images, except where the prior found a wire
    that the frame alone did not show clearly enough. ``observe`` feeds it the rows of a resumed run.
    """

    takes_paths = True
    prepare_takes_camera = True

    def __init__(self, device: str = "cpu", *, track: bool = True, params=None) -> None:
        from wirenet.plumb import PlumbParams
        from wirenet.track import WireTracks

        self.device, self.params = device, PlumbParams() if params is None else params
        self.tracks = WireTracks() if track else None

    def prepare(self, image: torch.Tensor, camera: CameraModel | None = None) -> tuple:
        """``(row blocks, height, _FrameAlone or None)`` of one ``(H, W)`` uint8 image."""
        from wirenet.plumb import row_blocks

        blocks = row_blocks(image[None, None], params=self.params)[0]
        return blocks, image.shape[0], self._alone(blocks, image.shape[0], camera)

    def _alone(self, blocks: torch.Tensor, height: int, camera: CameraModel | None) -> _FrameAlone | None:
        # On CPU only: a worker would hold a CUDA context of its own for each frame's small work.
        if camera is None or torch.device(self.device).type != "cpu":
            return None
        try:
            matched = camera.for_image(blocks.shape[-1], height)
            votes_only = self.tracks is not None
            first = self._votes(blocks[None], height, matched, votes_only)[0]
            look = None
            if votes_only and not first.found and self.params.line_z_min is not None:
                look = self._second_look(blocks[None], height, matched)
        except Exception:  # e.g. a camera that does not fit: the call runs again and says what is wrong
            return None
        return _FrameAlone(matched, votes_only, first, look)

    def _votes(self, means: torch.Tensor, height: int, camera: CameraModel, votes_only: bool) -> list[Detection]:
        from wirenet.plumb import plumb_line_from_blocks

        # With the prior, a frame the votes miss is looked at near the last wire first, and only
        # then by the second look: a faint frame's wire is likelier where it just was.
        params = replace(self.params, line_z_min=None) if votes_only else self.params
        with torch.no_grad():
            out = plumb_line_from_blocks(means, height=height, camera=camera, params=params)
        return [Detection(bool(f), float(x) if f else None, float(z))
                for f, x, z in zip(out["found"].tolist(), out["x"].tolist(), out["z"].tolist())]

    def _second_look(self, means: torch.Tensor, height: int, camera: CameraModel) -> Detection:
        from wirenet.plumb import line_sum_look

        with torch.no_grad():
            look = line_sum_look(means, height=height, camera=camera, params=self.params)
        found = bool(look["found"][0])
        return Detection(found, float(look["x"][0]) if found else None, float(look["z"][0]))

    def observe(self, path: str, found: bool, x: float | None, *, width: int) -> None:
        """A result from before (a resumed run's rows, in file order)."""
        if self.tracks is not None:
            self.tracks.update(path, found, x, width=width)

    def __call__(self, prepared: list[tuple], camera: CameraModel, view: str,
                 paths: Sequence[str] | None = None) -> list[Detection]:
        from wirenet.plumb import plumb_line_from_blocks

        means = torch.stack([p[0] for p in prepared]).to(self.device)
        height, width = prepared[0][1], means.shape[-1]
        tracking = self.tracks is not None and paths is not None
        alone = [p[2] if len(p) > 2 else None for p in prepared]
        if all(a is not None and a.camera == camera and a.votes_only == tracking for a in alone):
            detections = [a.first for a in alone]
        else:
            alone = [None] * len(prepared)
            detections = self._votes(means, height, camera, tracking)
        if not tracking:
            return detections
        for i, path in enumerate(paths):  # in file order: each frame's window follows the frames before
            window = None if detections[i].found else self.tracks.window(path, width=width)
            if window is not None:
                with torch.no_grad():
                    again = plumb_line_from_blocks(means[i:i + 1], height=height, camera=camera, params=self.params,
                                                   window=torch.tensor([window]))
                if bool(again["found"][0]):
                    detections[i] = Detection(True, float(again["x"][0]), float(again["z"][0]))
            if not detections[i].found and self.params.line_z_min is not None:
                look = alone[i].look if alone[i] is not None else self._second_look(means[i:i + 1], height, camera)
                if look.found:
                    detections[i] = look
            self.tracks.update(path, detections[i].found, detections[i].x, width=width)
        return detections


def default_workers() -> int:
    """Decode processes for a run: one per core, 1 to 4.

    On 2 cores, 64 full-size twin JPEGs took 9.1 s decoded in-process, 8.8 s with one worker and
    5.9 s with two when decoding (about 80 ms an image on that machine) was as slow as the
    detector. On the present one (decoding 21 ms, the detector about 45 ms a frame), where the
    workers also detect each frame (:class:`PlumbEngine`), the 128 frames of
    ``bench/full_run.py --full-count 128`` took 7.3-8.1 s in-process, 8.6-8.8 s with one worker
    (decoding and detecting one file after another, plus handing each over) and 6.1 s with two.
    """
    return max(1, min(4, os.cpu_count() or 1))


class _Decoded:
    """What a decode worker hands over for one file: the engine's input, or why there is none."""

    __slots__ = ("index", "item", "width", "height", "error")

    def __init__(self, index: int, item=None, width: int | None = None, height: int | None = None,
                 error: str = "") -> None:
        self.index, self.item, self.width, self.height, self.error = index, item, width, height, error


class _DecodeFiles(Dataset):
    """Decodes ``files[i]`` (and runs ``prepare`` on it, given ``cameras[i]`` where there are
    cameras); never raises, so a bad file cannot stop the loader."""

    def __init__(self, files: Sequence[str], prepare: Callable | None,
                 cameras: Sequence[CameraModel] | None = None) -> None:
        self.files, self.prepare, self.cameras = files, prepare, cameras

    def __len__(self) -> int:
        return len(self.files)

    def __getitem__(self, index: int) -> _Decoded:
        path = self.files[index]
        try:
            image = read_gray(path)
        except ImageError as exc:
            return _Decoded(index, error=str(exc))
        except Exception as exc:  # a decoder failure we did not foresee is that file's problem only
            return _Decoded(index, error=f"{path}: cannot decode ({type(exc).__name__}: {exc})")
        height, width = image.shape
        item = torch.from_numpy(image)
        if self.prepare is not None:
            try:
                item = self.prepare(item) if self.cameras is None else self.prepare(item, self.cameras[index])
            except Exception as exc:
                return _Decoded(index, width=width, height=height,
                                error=f"{path}: cannot prepare for detection ({type(exc).__name__}: {exc})")
        else:
            item = item.numpy()
        return _Decoded(index, item, width, height)


def _unbatched(item):
    return item


def _worker_init(_: int) -> None:
    import cv2

    cv2.setNumThreads(1)  # each worker decodes one image at a time; threads would fight the engine's
    torch.set_num_threads(1)  # and so would the torch threads of an engine's prepare


def _worker_context():
    """Workers start as fresh interpreters (``spawn``), never as forks of this one.

    A forked child inherits OpenCV's and OpenMP's thread pools mid-state, and its first OpenCV call
    can hang for ever (seen with ``cv2.setNumThreads`` after the parent had run cv2). ``forkserver``
    avoids that but outlives a run killed by SIGKILL: its workers hold the server's liveness pipe
    and watch their own parent, the server, so both wait for ever. A spawned worker's parent is
    this process, and torch's worker loop exits when it is gone.
    """
    import multiprocessing

    return multiprocessing.get_context("spawn")


def _worker_died(exc: Exception) -> bool:
    """The loader's words for a worker that crashed (as opposed to workers that cannot start).

    The loader checks its workers every few seconds while it waits. (Its ``timeout`` option is
    not used: with it, a crash would only be noticed when the timeout ran out.) A worker that
    dies with a decoded image still in the queue takes that image with it: the tensor travels as
    a file descriptor that the main process fetches from the worker when it unpickles the item,
    and that fails with ``EOFError`` or a ``ConnectionError`` (every other error of a file is
    caught in the worker, see :class:`_DecodeFiles`).
    """
    return isinstance(exc, (EOFError, ConnectionError)) or "exited unexpectedly" in str(exc)


def _iterate_without_child_signal(loader: DataLoader):
    """``iter(loader)``, with the SIGCHLD handler that torch installs for its workers taken off again.

    That handler raises wherever the main thread happens to be when a worker dies: often in the
    caller's code between two batches, outside :func:`_decode_in_order`, where the crash cannot be
    handled and the run stopped (about one run in eight of ``tests/test_detect.py``'s crashing
    worker). Without it, the loader notices a dead worker while it waits for the next file and
    raises there (see :func:`_worker_died`).
    """
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "SIGCHLD"):
        return iter(loader)  # torch installs no handler outside the main thread
    previous = signal.getsignal(signal.SIGCHLD)
    iterator = iter(loader)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL if previous is None else previous)
    return iterator


def _decode_in_order(dataset: _DecodeFiles, workers: int, log: Callable[[str], None], *, ahead: int = 2):
    """Yield ``dataset[i]`` for every i in order, decoding up to ``ahead`` files ahead in ``workers``
    processes (at least one per worker).

    A worker that dies raises in the loader; the run then goes on from the file it was
    waiting for with one worker and nothing decoded ahead, so that a second failure points at
    exactly one file, which gets an error row. Workers that cannot start at all (a main module
    that fails when a worker imports it) are given up for decoding in this process.
    """
    start, careful = 0, False
    while start < len(dataset):
        n_workers = 0 if not workers else (1 if careful else workers)
        loader = DataLoader(dataset, batch_size=None, sampler=range(start, len(dataset)), num_workers=n_workers,
                            collate_fn=_unbatched, worker_init_fn=_worker_init if n_workers else None,
                            multiprocessing_context=_worker_context() if n_workers else None,
                            prefetch_factor=(1 if careful else -(-ahead // n_workers)) if n_workers else None)
        try:
            for decoded in _iterate_without_child_signal(loader) if n_workers else loader:
                yield decoded
                start = decoded.index + 1
                if careful:  # past the suspect file: back to decoding ahead
                    careful = False
                    break
            else:
                return
        except (RuntimeError, EOFError, ConnectionError) as exc:
            if not n_workers:
                raise
            path = dataset.files[start]
            if not _worker_died(exc):
                log(f"warning: decode workers could not start ({' '.join(str(exc).split())[:200]}); "
                    f"decoding in this process instead")
                workers, careful = 0, False
            elif careful:  # it failed again with nothing else in flight: this file is the cause
                log(f"warning: {path}: the decoder crashed on this file; it gets an error row")
                yield _Decoded(start, error=f"{path}: the decoder crashed on this file ({exc})")
                start += 1
                careful = False
            else:
                log(f"warning: a decode worker failed near {path} ({exc}); retrying from there")
                careful = True
        finally:
            del loader


def _worker_importing_main() -> bool:
    """Whether this process is a spawned worker still importing the main script (where a script
    that starts a run at import time, without ``if __name__ == "__main__":``, starts it again)."""
    import multiprocessing

    # multiprocessing's own check for this state (_check_not_importing_main) reads the same flag
    return bool(getattr(multiprocessing.current_process(), "_inheriting", False))


def run_detect(paths: Sequence[str | os.PathLike], *, out: str | os.PathLike, preset: str = DEFAULT_PRESET,
               engine: str = "torch", device: str = "cpu", camera: CameraModel | None = None,
               view: str | None = None, batch_size: int = 8, workers: int | None = None, progress: bool = True,
               overlays: str | os.PathLike | None = None, overlay_which: str = "missed",
               log: Callable[[str], None] = print, detector: Engine | None = None,
               params: str | os.PathLike | None = None, track: bool = True, segments: str = "opencv",
               plumb=None) -> RunSummary:
    """Detect the wire in every image under ``paths`` and append one row per file to ``out``.

    Args:
        paths: files and folders (searched recursively).
        out: the results CSV; rows already there are kept and their files skipped (resume).
        preset, engine, device: the detector (see :func:`make_engine`).
        camera: the camera for every file; ``None`` takes the camera of each file's view.
        view: the view whose paper parameters to use for every file; ``None`` reads it from the folders.
        batch_size: images per engine call; their rows are made durable together.
        workers: decode processes (default :func:`default_workers`); 0 decodes in this process.
        progress: a progress bar with images per second and the time left.
        overlays: a folder for pictures of detections (:func:`wirenet.overlay.write_overlay`): the
            frame with the detected line and the evidence the head used.
        overlay_which: which images get one: ``"missed"`` (no wire found), ``"all"``, or a glob
            pattern matched against the path (``"*session3/LtoR/*"``).
        detector: overrides the engine.
        params: a ``wirenet learn`` params file to run (see :func:`make_engine`); ``preset`` then
            only names the rows' ``preset`` column.
        track: the default detector's sequence prior (:mod:`wirenet.track`): a frame where the
            wire is not clear enough to be found anywhere is looked at again near where it was a
            few frames before (numbered files in one folder). A resumed run takes it up from the
            rows already written, so its rows equal an uninterrupted run's.
        segments: the torch engine's lines stage for the paper's presets: ``"opencv"``
            (``cv2.HoughLinesP`` bit for bit, the opencv engine's answer) or ``"tensor"`` (faster
            on dense edge maps, not OpenCV's segments; see :class:`wirenet.pipeline.PaperSegments`).
        plumb: the default detector's settings, a :class:`wirenet.plumb.PlumbParams` (``wirenet``
            preset only; None: its defaults). The rows do not record them: give a resumed run
            the same settings.

    Rows are written in the order of the file list (folders depth first, names sorted), whatever
    the number of workers. The workers are fresh interpreters that import the main script: a
    script that starts a run at import time runs it again in each of them, where this returns at
    once (``ran=False``) with a hint to start it under ``if __name__ == "__main__":``.

    Raises:
        DataError: a path that does not exist, or no image file at all under ``paths``.
    """
    if _worker_importing_main():
        # One of this run's own decode workers, importing a script that starts the run at import
        # time: a second run here would write every row again. Skipped, the worker goes on to decode.
        log("wirenet detect: not run again in a decode worker that is importing the main script; "
            "start the run under `if __name__ == \"__main__\":` so that workers do not import it twice")
        return RunSummary(ran=False)
    if view is not None and view not in paper.VIEWS:
        raise DataError(f"--view {view!r}: choose one of {', '.join(paper.VIEWS)}")
    if workers is None:
        workers = default_workers()
    if int(workers) != workers or workers < 0:
        raise ValueError(f"workers must be a non-negative integer, got {workers!r}")
    detector = detector or make_engine(preset, engine, device=device, params=params, track=track,
                                       segments=segments, plumb=plumb)
    summary = RunSummary()
    overlay_jobs: list[tuple[str, CameraModel, str]] = []  # the batch's images that may get an overlay

    def note_empty(folder) -> None:
        summary.empty_folders.append(str(folder))
        log(f"warning: {folder}: no image files ({', '.join(sorted(e[1:] for e in IMAGE_EXTENSIONS))}) in this folder")

    files = [os.fspath(f) for f in iter_image_files(paths, on_empty_folder=note_empty)]  # paths only, never pixels
    if not files:
        raise DataError(f"no image files under {', '.join(map(str, paths))}")
    cameras: dict[tuple, CameraModel] = {}
    with ResultsFile(out) as results:
        todo = [f for f in files if f not in results.done]
        summary.skipped = len(files) - len(todo)
        if not todo:
            log(f"nothing to do: all {len(files)} files are already in {out}")
            return summary
        if summary.skipped:
            log(f"resuming: {summary.skipped} of {len(files)} files already in {out}")
            if hasattr(detector, "observe"):  # e.g. the sequence prior picks up where the run stopped
                for f in files:
                    row = results.done_rows.get(f)
                    if row is not None and not row.get("error") and (row.get("width") or "").isdigit():
                        found = row.get("found") == "true"
                        detector.observe(f, found, float(row["x"]) if found and row.get("x") else None,
                                         width=int(row["width"]))
        pending: list[tuple[str, object, dict]] = []  # one engine call: same size, view and camera
        rows: dict[str, dict[str, str]] = {}
        order: list[str] = []
        bar = tqdm(total=len(todo), disable=not progress, unit="img", desc="detect", dynamic_ncols=True)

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
            if overlays is not None:  # after the rows are durable: a failed picture costs no row
                found = {row["path"]: row for row in batch_rows}
                for path, matched, file_view in overlay_jobs:
                    summary.overlays += _overlay(overlays, overlay_which, found[path], matched, preset, file_view, log,
                                                 plumb)
                overlay_jobs.clear()
            bar.update(len(batch_rows))
            bar.set_postfix(found=summary.found, errors=summary.errors, refresh=False)

        # each file's view and camera (before it is matched to the image's size), known from its path
        presets: dict[str, CameraModel] = {}
        file_views = [view or infer_view(path) or DEFAULT_VIEW for path in todo]
        bases = [camera or presets.get(v) or presets.setdefault(v, CameraModel.preset(paper.VIEW_CAMERA[v]))
                 for v in file_views]
        dataset = _DecodeFiles(todo, getattr(detector, "prepare", None),
                               bases if getattr(detector, "prepare_takes_camera", False) else None)
        with bar:
            # A whole batch ahead (and one file per worker): with less, the workers sit idle while a
            # batch is detected, and the next one waits for them (1.6 instead of 2.4 s of waiting on
            # 128 frames at 4000 x 3000, two workers).
            ahead = batch_size + (workers or 0)
            for decoded in _decode_in_order(dataset, workers, log, ahead=ahead):
                path, file_view, base = todo[decoded.index], file_views[decoded.index], bases[decoded.index]
                extra = {"view": file_view, "camera": base.name, "preset": preset,
                         "width": decoded.width, "height": decoded.height}
                order.append(path)
                try:
                    if decoded.error:
                        raise ImageError(decoded.error)
                    key = (base, decoded.width, decoded.height)
                    matched = cameras.get(key) or cameras.setdefault(key, base.for_image(decoded.width, decoded.height))
                except ImageError as exc:
                    rows[path] = format_row(path=path, error=str(exc), **extra)
                except CameraError as exc:
                    rows[path] = format_row(path=path, error=f"{path}: {exc}", **extra)
                else:
                    batch_key = (matched, file_view, decoded.width, decoded.height)
                    if pending and pending[0][2]["batch_key"] != batch_key:
                        _run_batch(pending, detector, rows)  # another size, camera or view: its own engine call
                        pending.clear()
                    pending.append((path, decoded.item, dict(extra, camera_model=matched, batch_key=batch_key)))
                    overlay_jobs.append((path, matched, file_view))
                if len(order) >= batch_size:
                    flush()
            flush()
    return summary


def _overlay(folder, which: str, row: dict, camera: CameraModel, preset: str, view: str,
             log: Callable[[str], None], plumb=None) -> int:
    """Write the overlay of one result row when ``which`` selects it; 1 if written."""
    import fnmatch

    found = row["found"] == "true"
    if row["error"] or not (which == "all" or (which == "missed" and not found)
                            or (which not in ("all", "missed") and fnmatch.fnmatch(row["path"], which))):
        return 0
    from wirenet.overlay import write_overlay

    detection = Detection(found, float(row["x"]) if found else None, float(row["score"]) if row["score"] else None)
    try:
        write_overlay(folder, row["path"], camera=camera, detection=detection, preset=preset, view=view, plumb=plumb)
    except Exception as exc:  # a picture is a by-product: say so and go on
        log(f"warning: {row['path']}: no overlay ({exc})")
        return 0
    return 1


def _run_batch(pending, detector: Engine, rows: dict) -> None:
    images = [image for _, image, _ in pending]
    meta = pending[0][2]
    try:
        if getattr(detector, "takes_paths", False):
            detections = detector(images, meta["camera_model"], meta["view"], paths=[p for p, _, _ in pending])
        else:
            detections = detector(images, meta["camera_model"], meta["view"])
    except Exception as exc:  # a failure of the engine on one batch: error rows, the run goes on
        for path, _, extra in pending:
            info = {k: v for k, v in extra.items() if k not in ("camera_model", "batch_key")}
            rows[path] = format_row(path=path, error=f"{path}: detection failed ({type(exc).__name__}: {exc})",
                                    **info)
        return
    for (path, _, extra), detection in zip(pending, detections):
        info = {k: v for k, v in extra.items() if k not in ("camera_model", "batch_key")}
        rows[path] = format_row(path=path, found=detection.found, x=detection.x, score=detection.score, **info)
