"""The benchmarks' own argument checks: a bad argument stops a run before any frame is rendered."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("index", ["810", "-1"])
def test_no_wire_refuses_a_frame_number_past_a_session(index, tmp_path):
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "no_wire.py"), "--seeds", "1", "2", "--index", "5",
                           index, "--out", str(tmp_path / "out.json")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2
    assert f"--index {index}: frame numbers run from 0 to 800" in done.stderr
    assert not (tmp_path / "out.json").exists()
