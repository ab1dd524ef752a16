"""Finding image files, decoding them to 8-bit grey, and reading views from a dataset's folders.

Every failure on one file is an :class:`ImageError` whose message names the file and the reason;
callers turn it into an error row and go on with the rest of the batch.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np

from wirenet import paper

__all__ = ["IMAGE_EXTENSIONS", "ImageError", "DataError", "iter_image_files", "read_gray", "infer_view",
           "infer_session"]

IMAGE_EXTENSIONS: frozenset[str] = frozenset({".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff"})


class ImageError(ValueError):
    """One file cannot be used as an image; the message says which and why."""


class DataError(ValueError):
    """An argument naming data cannot be used at all (a missing path, a folder with no images)."""


def iter_image_files(paths: Iterable[str | os.PathLike], *, on_empty_folder=None) -> Iterator[Path]:
    """Yield the image files under ``paths``, each once, in a stable sorted order.

    Files named directly are yielded whatever their extension (a bad one gets an error row later);
    folders are walked recursively for the extensions in :data:`IMAGE_EXTENSIONS` (any case).
    Symbolic links to folders are followed, but each real folder is visited once, so link loops end.

    Args:
        paths: files and folders.
        on_empty_folder: called with each folder that holds no image file and no subfolder (a
            view folder that was never filled, say), and with a named folder that holds no image
            file anywhere below it (default: nothing).

    Raises:
        DataError: a path that does not exist.
    """
    seen_files: set[str] = set()
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise DataError(f"{raw}: no such file or folder")
        if path.is_file():
            key = os.path.realpath(path)
            if key not in seen_files:
                seen_files.add(key)
                yield path
            continue
        found = 0
        reported: list[Path] = []

        def empty_leaf(folder: Path) -> None:
            reported.append(folder)
            if on_empty_folder is not None:
                on_empty_folder(folder)

        for file in _walk_folder(path, empty_leaf):
            key = os.path.realpath(file)
            if key in seen_files:
                continue
            seen_files.add(key)
            found += 1
            yield file
        if found == 0 and on_empty_folder is not None and path not in reported:
            on_empty_folder(path)


def _walk_folder(root: Path, on_empty_leaf) -> Iterator[Path]:
    visited: set[str] = set()
    stack = [root]
    while stack:
        folder = stack.pop()
        real = os.path.realpath(folder)
        if real in visited:  # a symlink loop or a folder reached twice
            continue
        visited.add(real)
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError:
            continue  # unreadable folder: nothing in it can be listed, let alone read
        subfolders = []
        images = 0
        for entry in entries:
            try:
                is_dir = entry.is_dir()  # follows symlinks
            except OSError:
                continue
            if is_dir:
                subfolders.append(Path(entry.path))
            elif os.path.splitext(entry.name)[1].lower() in IMAGE_EXTENSIONS:
                images += 1
                yield Path(entry.path)
        if not images and not subfolders:
            on_empty_leaf(folder)
        stack.extend(reversed(subfolders))  # depth first, in name order


def read_gray(path: str | os.PathLike) -> np.ndarray:
    """Decode an image file to an ``(H, W)`` uint8 grey array.

    Colour images are converted with ``cv2.COLOR_BGR2GRAY`` (alpha dropped), 16-bit images are
    brought to 8 bits by rounding ``v / 257`` (so 65535 -> 255), float TIFFs in [0, 1] are scaled by 255.

    Raises:
        ImageError: empty, unreadable, truncated or non-image files, with the reason.
    """
    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)  # works for non-ASCII names, unlike cv2.imread on some systems
    except PermissionError:
        raise ImageError(f"{path}: permission denied") from None
    except OSError as exc:
        raise ImageError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if data.size == 0:
        raise ImageError(f"{path}: empty file (0 bytes)")
    if data[:2].tobytes() == b"\xff\xd8" and not _jpeg_has_end(data):
        raise ImageError(f"{path}: truncated JPEG (no end-of-image marker)")
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise ImageError(f"{path}: not a decodable image ({data.size} bytes)")
    return to_gray_u8(image, name=str(path))


def _jpeg_has_end(data: np.ndarray) -> bool:
    # A complete JPEG ends with FF D9; some writers append padding, so look at the last few bytes.
    tail = data[-64:].tobytes()
    return b"\xff\xd9" in tail


def to_gray_u8(image: np.ndarray, *, name: str = "image") -> np.ndarray:
    """Bring a decoded image of any common layout and depth to ``(H, W)`` uint8."""
    if image.ndim == 3:
        channels = image.shape[2]
        if channels == 1:
            image = image[:, :, 0]
        elif channels == 2:  # grey + alpha
            image = image[:, :, 0]
        elif channels == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        elif channels == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
        else:
            raise ImageError(f"{name}: unsupported number of channels ({channels})")
    elif image.ndim != 2:
        raise ImageError(f"{name}: unsupported image shape {image.shape}")
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if image.dtype == np.uint16:
        return ((image.astype(np.uint32) * 2 + 257) // 514).astype(np.uint8)  # round(v / 257)
    if image.dtype == np.int8:
        return (image.astype(np.int16) + 128).astype(np.uint8)
    if image.dtype == np.int16:
        return ((image.astype(np.int32) + 32768) // 257).astype(np.uint8)
    if image.dtype in (np.float32, np.float64):
        scale = 255.0 if float(np.nanmax(image)) <= 1.0 else 1.0
        return np.clip(np.rint(np.nan_to_num(image) * scale), 0, 255).astype(np.uint8)
    raise ImageError(f"{name}: unsupported pixel type {image.dtype}")


_SESSION_RE = re.compile(r"session[_\- ]?(\d+)$", re.IGNORECASE)
_VIEWS_LOWER = {v.lower(): v for v in paper.VIEWS}


def infer_view(path: str | os.PathLike) -> str | None:
    """The view (``LtoL``, ``LtoR``, ``RtoL``, ``RtoR``) named by the nearest parent folder, if any."""
    for part in reversed(Path(path).parent.parts):
        view = _VIEWS_LOWER.get(part.lower())
        if view is not None:
            return view
    return None


def infer_session(path: str | os.PathLike) -> int | None:
    """The session number named by a parent folder ``session<N>``, if any."""
    for part in reversed(Path(path).parent.parts):
        match = _SESSION_RE.match(part)
        if match:
            return int(match.group(1))
    return None
