"""The folder of derived tables: read back bit for bit, keyed by inputs and code, never in the way."""

import types

import pytest
import torch

from wirenet import cache
from wirenet.cache import cache_dir, stored
from wirenet.plumb import PlumbParams, line_sums
from wirenet.plumb.blocks import _block_size
from wirenet.plumb.line_sums import _computed_line_noise, _line_noise
from wirenet.synth import view_camera


class _Counted:
    """A table's computation that counts its calls."""

    def __init__(self, table: torch.Tensor) -> None:
        self.table, self.calls = table, 0

    def __call__(self) -> torch.Tensor:
        self.calls += 1
        return self.table.clone()


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("WIRENET_CACHE_DIR", str(tmp_path / "cache"))
    return tmp_path / "cache"


def _source_module(tmp_path, text: str) -> types.ModuleType:
    """A module whose file holds ``text``: its code, as :func:`stored` sees it."""
    path = tmp_path / "table_source.py"
    path.write_text(text)
    module = types.ModuleType("table_source")
    module.__file__ = str(path)
    return module


def test_a_table_is_computed_once_and_read_back_bit_for_bit(folder):
    table = torch.randn(7, 11, dtype=torch.float64) * 1e-30  # subnormal-range values survive too
    compute = _Counted(table)
    first = stored("test", {"n": 7}, compute, sources=())
    again = stored("test", {"n": 7}, compute, sources=())
    assert compute.calls == 1
    assert torch.equal(first, table) and torch.equal(again, table) and again.dtype == torch.float64
    assert [p.name for p in folder.iterdir()] == [p.name for p in folder.glob("test-*.pt")] != []


def test_another_key_or_other_code_is_another_table(folder, tmp_path):
    compute = _Counted(torch.ones(3))
    source = _source_module(tmp_path, "A = 1\n")
    stored("test", {"n": 3}, compute, sources=(source,))
    stored("test", {"n": 4}, compute, sources=(source,))
    assert compute.calls == 2
    (tmp_path / "table_source.py").write_text("A = 2\n")  # an edit to the code that computes it
    cache._source_digest.cache_clear()  # read once per process: code does not change under a running one
    stored("test", {"n": 3}, compute, sources=(source,))
    assert compute.calls == 3
    assert len(list(folder.glob("test-*.pt"))) == 3


def test_a_corrupt_or_foreign_file_is_computed_again_and_replaced(folder):
    compute = _Counted(torch.arange(5.0))
    stored("test", {"n": 5}, compute, sources=())
    (path,) = folder.glob("test-*.pt")
    path.write_bytes(b"not a torch file")
    assert torch.equal(stored("test", {"n": 5}, compute, sources=()), torch.arange(5.0)) and compute.calls == 2
    # a valid file under the name, made for another description (e.g. a hash prefix shared)
    torch.save({"description": "something else", "table": torch.zeros(5)}, path)
    assert torch.equal(stored("test", {"n": 5}, compute, sources=()), torch.arange(5.0)) and compute.calls == 3
    assert torch.equal(stored("test", {"n": 5}, compute, sources=()), torch.arange(5.0)) and compute.calls == 3


def test_a_path_that_is_a_file_only_costs_the_computation(tmp_path, monkeypatch):
    """The folder's place is a file (a read-only mode would not stop root, who runs CI)."""
    blocked = tmp_path / "a-file"
    blocked.write_text("")
    monkeypatch.setenv("WIRENET_CACHE_DIR", str(blocked / "cache"))
    compute = _Counted(torch.ones(2))
    assert torch.equal(stored("test", {}, compute, sources=()), torch.ones(2))
    assert torch.equal(stored("test", {}, compute, sources=()), torch.ones(2))
    assert compute.calls == 2 and blocked.read_text() == ""
    assert not any(p.name.endswith(".tmp") for p in tmp_path.rglob("*") if p.is_file())


def test_off_computes_every_time_and_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.setenv("WIRENET_CACHE_DIR", "off")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_dir() is None
    compute = _Counted(torch.ones(2))
    stored("test", {}, compute, sources=())
    stored("test", {}, compute, sources=())
    assert compute.calls == 2 and list(tmp_path.iterdir()) == []


def test_the_folder_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv("WIRENET_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "wirenet"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "wirenet"
    monkeypatch.setenv("WIRENET_CACHE_DIR", str(tmp_path / "mine"))
    assert cache_dir() == tmp_path / "mine"


@pytest.mark.parametrize("kernel", ["laplace", "blurred"])
def test_the_line_noise_read_back_equals_the_computed_one(folder, kernel, monkeypatch):
    """The detector's noise tables through the folder: computed on the first call of a process,
    read in the next (here: after the in-process cache is cleared), equal bit for bit; another
    camera is its own file."""
    width, height = 400, 300
    camera = view_camera("LtoR").for_image(width, height)
    block, max_tilt = _block_size(width, PlumbParams()), PlumbParams().max_tilt
    computed = _computed_line_noise(camera, height, width, block, max_tilt, kernel)
    _line_noise.cache_clear()
    first = _line_noise(camera, height, width, block, max_tilt, kernel)
    _line_noise.cache_clear()
    calls = []
    real = line_sums._computed_line_noise
    monkeypatch.setattr(line_sums, "_computed_line_noise", lambda *args: calls.append(args) or real(*args))
    try:
        again = _line_noise(camera, height, width, block, max_tilt, kernel)
        other = _line_noise(view_camera("RtoR").for_image(width, height), height, width, block, max_tilt, kernel)
    finally:
        _line_noise.cache_clear()  # the tables of this test's folder stay out of later tests
    assert torch.equal(first, computed) and torch.equal(again, computed)
    assert len(calls) == 1 and calls[0][0] != camera  # only the other camera was computed
    assert not torch.equal(other, computed)
    assert len(list(folder.glob("line-noise-*.pt"))) == 2
