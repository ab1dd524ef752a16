"""wirenet/ops/_native.py: the C++ loops' sources travel with the package, and a header's change rebuilds them."""

import fnmatch
import tomllib
from pathlib import Path

from wirenet.ops import _native

ROOT = Path(__file__).resolve().parents[1]


def test_the_package_data_holds_every_csrc_file():
    """An install that is not editable builds the loops from the package's own copy of ``csrc``:
    every source and header there must be named by the package data (a header that is not is
    missing from the wheel, and every loop's build fails)."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    globs = config["tool"]["setuptools"]["package-data"]["wirenet.ops"]
    sources = sorted(p.name for p in _native._SOURCES.iterdir() if p.is_file())
    assert any(name.endswith(".h") for name in sources) and any(name.endswith(".cpp") for name in sources)
    missing = [name for name in sources if not any(fnmatch.fnmatch(f"csrc/{name}", g) for g in globs)]
    assert not missing, f"pyproject.toml's package data does not ship {missing}"


def test_a_header_change_changes_the_build_flags(tmp_path, monkeypatch):
    """torch rebuilds a cached extension when its source or flags change; the flags name the headers' contents."""
    (tmp_path / "a.h").write_text("#pragma once\n")
    monkeypatch.setattr(_native, "_SOURCES", tmp_path)
    before = _native._headers_flag()
    assert before == _native._headers_flag()
    (tmp_path / "a.h").write_text("#pragma once\n// changed\n")
    assert _native._headers_flag() != before
