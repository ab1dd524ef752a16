"""Importing wirenet: the allocator setting it makes for torch (``wirenet/__init__.py``)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

_PROBE = """
import os, re, torch
import wirenet
big = torch.ones(64 << 20, dtype=torch.uint8)  # 64 MB, touched
with open("/proc/self/smaps_rollup") as f:
    huge = int(re.search(r"AnonHugePages:\\s+(\\d+) kB", f.read()).group(1))
print(os.environ.get("THP_MEM_ALLOC_ENABLE"), huge)
"""


def _probe(env_value: str | None) -> tuple[str, int]:
    env = {k: v for k, v in os.environ.items() if k != "THP_MEM_ALLOC_ENABLE"}
    if env_value is not None:
        env["THP_MEM_ALLOC_ENABLE"] = env_value
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    value, huge = out.stdout.split()
    return value, int(huge)


def _thp_mode() -> str | None:
    path = Path("/sys/kernel/mm/transparent_hugepage/enabled")
    if not path.exists():
        return None
    return re.search(r"\[(\w+)\]", path.read_text()).group(1)


@pytest.mark.skipif(not Path("/proc/self/smaps_rollup").exists(), reason="Linux only: reads /proc/self/smaps_rollup")
def test_large_tensors_get_huge_pages_unless_the_user_says_no():
    value, huge = _probe(None)
    assert value == "1"
    if _thp_mode() in ("madvise", "always"):
        assert huge >= 2048, f"a 64 MB tensor got {huge} kB of huge pages"
    value, huge = _probe("0")
    assert value == "0"  # the user's choice is kept
    if _thp_mode() == "madvise":
        assert huge == 0, f"THP_MEM_ALLOC_ENABLE=0, yet {huge} kB of huge pages"
