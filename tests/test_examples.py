"""The gallery in ``examples/``: every script runs as its docstring says, on small settings, and
prints what it promises; none leaves files behind unless told where to keep them."""

import getpass
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Each script with settings small enough for the default suite (7-25 s each on two cores), and a
# pattern its output must hold: the line that says what the example shows.
EXAMPLES = {
    # every op's line: GaussianBlur, filter2D, Canny, undistort and HoughLinesP, each at 0
    "parity_with_opencv.py": ([], r"(?s)(.*?\s0 differing (pixels|images) of \d+){5}"),
    "reproduce_table_ix.py": (["--per-cell", "1", "--scale", "0.1"], r"\| RtoR \| wirenet \|"),
    "sequence_prior.py": (["--frames", "3"], r"with the prior \d/3, frame by frame \d/3"),
    "hot_pixels.py": (["--per-view", "1", "--sessions", "3"], r"right: \d of 4 with the repair off, \d with it on"),
    "learn_thresholds.py": (["--per-cell", "2", "--epochs", "1", "--scale", "0.1"],
                            r"\| train124 \| gch \| gradient \| RtoR \|"),
    "train_cnn_frontend.py": (["--per-cell", "2", "--epochs", "1", "--scale", "0.1"], r"\| RtoR \| cnn \|"),
}


def test_every_example_is_listed_here():
    assert sorted(EXAMPLES) == sorted(p.name for p in (ROOT / "examples").glob("*.py"))


@pytest.mark.parametrize("script", sorted(EXAMPLES))
def test_the_example_runs_and_leaves_nothing_behind(script, tmp_path):
    args, promise = EXAMPLES[script]
    scratch = tmp_path / "tmp"  # the scripts' temporary folders go here, and must be gone after
    scratch.mkdir()
    # torch.compile's cache stays where it is (under the usual TMPDIR): compiling afresh would
    # double these runs, and the cache is torch's, not the script's
    inductor = os.environ.get("TORCHINDUCTOR_CACHE_DIR",
                              os.path.join(tempfile.gettempdir(), f"torchinductor_{getpass.getuser()}"))
    env = {**os.environ, "TMPDIR": str(scratch), "TORCHINDUCTOR_CACHE_DIR": inductor}
    done = subprocess.run([sys.executable, str(ROOT / "examples" / script), *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert re.search(promise, done.stdout), done.stdout[-3000:]
    assert not re.search(r"\b[1-9][\d,]* differing", done.stdout), done.stdout[-3000:]  # parity is exact
    # inductor writes its precompiled headers under TMPDIR whatever its cache dir says: torch's, not the script's
    assert [p.name for p in scratch.iterdir() if not p.name.startswith("torchinductor_")] == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tmp"]  # nothing written where it was run
