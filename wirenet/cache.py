"""A folder of derived tables that take seconds to compute and are the same for the same inputs.

The detector's line-noise tables (one per camera, image size and kernel of its second look) take
2-3 s each at 4000 x 3000 on two cores, so a short ``wirenet detect`` run over a few images of
four cameras spent most of its time on them. :func:`stored` keeps such a table in a file and
reads it back in later processes.

Where: ``$WIRENET_CACHE_DIR``, else ``$XDG_CACHE_HOME/wirenet``, else ``~/.cache/wirenet``;
``WIRENET_CACHE_DIR=off`` turns the folder off (every table is computed, in every process).

Each file is named by a SHA-256 of all its table depends on: the inputs, the source files of the
modules that compute it and torch's version. Editing one of those modules, or another torch,
starts new files; the old ones are not read again (delete the folder to reclaim the space, a few
MB per camera). The file also holds the description it was made for, which must match. A file
that cannot be read is computed again and rewritten; a folder that cannot be written is skipped:
the cache never stops a run, it only saves time.

Example:
    >>> import os, tempfile
    >>> from unittest import mock
    >>> with mock.patch.dict(os.environ, {"WIRENET_CACHE_DIR": tempfile.mkdtemp()}):
    ...     first = stored("example", {"n": 3}, lambda: torch.arange(3.0), sources=())
    ...     again = stored("example", {"n": 3}, lambda: torch.zeros(3), sources=())  # read, not computed
    >>> again.tolist()
    [0.0, 1.0, 2.0]
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import tempfile
from collections.abc import Callable, Iterable
from functools import lru_cache
from pathlib import Path
from types import ModuleType

import torch

__all__ = ["cache_dir", "stored"]

#: The value of ``WIRENET_CACHE_DIR`` that turns the folder off.
OFF = "off"


def cache_dir() -> Path | None:
    """The folder :func:`stored` uses, from the environment at the time of the call; ``None`` when off."""
    chosen = os.environ.get("WIRENET_CACHE_DIR")
    if chosen is not None:
        return None if chosen.strip().lower() == OFF else Path(chosen).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "wirenet"


@lru_cache(maxsize=None)
def _source_digest(paths: tuple[str, ...]) -> str:
    digest = hashlib.sha256()
    for path in paths:
        digest.update(Path(path).read_bytes())
    return digest.hexdigest()


def stored(kind: str, key: dict, compute: Callable[[], torch.Tensor], *,
           sources: Iterable[ModuleType]) -> torch.Tensor:
    """``compute()``, or the tensor it returned for the same ``kind``, ``key`` and ``sources`` before.

    Args:
        kind: a short name for the table, the start of its file name (e.g. ``"line-noise"``).
        key: everything the table depends on besides the code, as JSON-serialisable values
            (floats as ``repr`` strings where they must match exactly).
        compute: computes the table (a CPU tensor) when no file holds it.
        sources: the modules whose code computes it: a change to any of their files makes a new key.

    Returns:
        The table, on the CPU. A table read from a file equals the one ``compute`` returned
        bit for bit (``torch.save`` keeps dtype and values).
    """
    files = tuple(inspect.getfile(module) for module in sources)
    description = json.dumps({"kind": kind, "key": key, "code": _source_digest(files), "torch": torch.__version__},
                             sort_keys=True)
    folder = cache_dir()
    if folder is None:
        return compute()
    path = folder / f"{kind}-{hashlib.sha256(description.encode()).hexdigest()[:32]}.pt"
    try:
        held = torch.load(path, weights_only=True)
        if isinstance(held, dict) and held.get("description") == description and isinstance(held.get("table"), torch.Tensor):
            return held["table"]
    except Exception:  # absent, truncated, written by something else: computed again below
        pass
    table = compute()
    temporary = None
    try:
        folder.mkdir(parents=True, exist_ok=True)
        # written beside and renamed, so a reader never sees half a file (and two writers race harmlessly)
        handle, temporary = tempfile.mkstemp(dir=folder, prefix=f".{kind}-", suffix=".tmp")
        with os.fdopen(handle, "wb") as file:
            torch.save({"description": description, "table": table}, file)
        os.replace(temporary, path)
    except (OSError, RuntimeError):  # read-only or full disk: the table is still returned
        if temporary is not None:
            Path(temporary).unlink(missing_ok=True)
    return table
