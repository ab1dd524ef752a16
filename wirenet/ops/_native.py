"""The project's C++ loops (``wirenet/ops/csrc``), built on first use with torch's extension toolchain.

An algorithm that is sequential by nature (``cv2.HoughLinesP``: each walk changes what every later
point sees) costs a tensor implementation many small operations per step, and so does one made of
thousands of small slices (the plumb-line detector's sums along lines, ``line_sums``); one that
touches a few cells of a large grid (the detector's votes, ``votes``) costs it the whole grid; and
a stage of a few integer operations per pixel (the exact remap, Canny, the Gaussian blur:
``remap``, ``canny``, ``gaussian_blur``) costs it full-size temporaries that travel through memory
between the operations, and so does a test that reads a pixel's 24 neighbours (a sensor's hot
pixels and spots: ``impulses``). A plain loop does the same work without those costs. Such a loop is built once per machine
and torch version by :func:`torch.utils.cpp_extension.load` (cached under
``TORCH_EXTENSIONS_DIR``, by default ``~/.cache/torch_extensions``), with the C++ compiler that
``torch.compile``'s CPU code uses too. It includes pybind11 alone (and ``csrc/buffers.h``), so a
build takes seconds. Where it cannot be built (no compiler, a read-only cache) or
``WIRENET_NATIVE=0`` is set, callers use their tensor implementation, which gives the same results.
"""

from __future__ import annotations

import hashlib
import os
import threading
import warnings
from pathlib import Path
from types import ModuleType

__all__ = ["native_module", "native_available"]

_SOURCES = Path(__file__).with_name("csrc")
# -ffp-contract=off: OpenCV's votes round two float32 products and their sum separately, which
# a fused multiply-add would not
_FLAGS = ["-O3", "-ffp-contract=off", "-fno-fast-math"]
_LOCK = threading.Lock()
_BUILT: dict[str, ModuleType] = {}
_FAILED: dict[str, str] = {}


def _disabled() -> bool:
    return os.environ.get("WIRENET_NATIVE", "1").strip().lower() in ("0", "false", "no", "off")


def _put_ninja_on_the_path() -> None:
    # torch's loader runs the ``ninja`` command; the ``ninja`` package installs it beside the
    # interpreter, which is not on PATH where a virtual environment is used without activating it
    try:
        import ninja
    except ImportError:
        return
    folders = os.environ.get("PATH", "").split(os.pathsep)
    if ninja.BIN_DIR not in folders:
        os.environ["PATH"] = os.pathsep.join([*folders, ninja.BIN_DIR])


def _headers_flag() -> str:
    """A define naming the contents of ``csrc/*.h``: torch rebuilds a cached extension when its
    source or flags change, and a header's change must count too."""
    digest = hashlib.sha256()
    for header in sorted(_SOURCES.glob("*.h")):
        digest.update(header.name.encode() + b"\0" + header.read_bytes())
    return f"-DWIRENET_CSRC_HEADERS={digest.hexdigest()[:16]}"


def native_module(name: str) -> ModuleType:
    """The compiled module of ``csrc/<name>.cpp``, built on the first call in a process (seconds,
    once per machine: later processes load the cached build).

    Raises:
        RuntimeError: ``WIRENET_NATIVE=0`` is set, or the build failed (the message holds the
            compiler's reason); later calls raise the same without building again.
    """
    if _disabled():
        raise RuntimeError(f"wirenet's C++ loop {name!r} is turned off (WIRENET_NATIVE=0)")
    with _LOCK:
        if name in _BUILT:
            return _BUILT[name]
        if name not in _FAILED:
            try:
                from torch.utils.cpp_extension import load

                _put_ninja_on_the_path()
                _BUILT[name] = load(name=f"wirenet_{name}", sources=[str(_SOURCES / f"{name}.cpp")],
                                    extra_cflags=[*_FLAGS, _headers_flag()], verbose=False)
                return _BUILT[name]
            except Exception as error:  # a missing compiler, headers or cache directory
                _FAILED[name] = f"{type(error).__name__}: {error}".strip()
                warnings.warn(f"wirenet could not build its C++ loop {name!r}; using the tensor implementation "
                              f"instead (same results, slower on a CPU). {_FAILED[name][:500]}",
                              RuntimeWarning, stacklevel=3)
        raise RuntimeError(f"wirenet's C++ loop {name!r} could not be built: {_FAILED[name]}")


def native_available(name: str) -> bool:
    """Whether :func:`native_module` gives ``name`` (building it if needed); never raises."""
    try:
        native_module(name)
    except RuntimeError:
        return False
    return True
