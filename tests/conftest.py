"""Suite-wide settings: small hypothesis runs by default, deep runs on demand.

    pytest                                    # few examples per test, fast on 2 cores
    WIRENET_EXAMPLES=20 pytest -m ""          # twenty times the examples, slow cases included

Tests set their own example counts through ``budget.examples``; the profile sets the rest.
"""

import os
import tempfile

import torch
from hypothesis import HealthCheck, settings

# CI draws the same examples every run (a red CI should be reproducible); a developer's runs draw
# new ones each time, which is how they keep finding cases.
settings.register_profile("default", deadline=None, suppress_health_check=[HealthCheck.too_slow],
                          derandomize=os.environ.get("CI") == "true")
settings.load_profile("default")

# Derived tables (wirenet.cache) go to a folder of this run's own, not the user's: a run starts
# from nothing and leaves nothing behind; the CLI's subprocesses inherit it.
_CACHE = tempfile.TemporaryDirectory(prefix="wirenet-test-cache-")
os.environ["WIRENET_CACHE_DIR"] = _CACHE.name

# The tests run on small images, where threads cost more than they save (and CI has 2 cores).
torch.set_num_threads(1)
