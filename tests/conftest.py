"""Suite-wide settings: small hypothesis runs by default, deep runs on demand.

    pytest                                    # few examples per test, fast on 2 cores
    WIRENET_EXAMPLES=20 pytest -m ""          # twenty times the examples, slow cases included

Tests set their own example counts through ``budget.examples``; the profile sets the rest.
"""

import torch
from hypothesis import HealthCheck, settings

settings.register_profile("default", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("default")

# The tests run on small images, where threads cost more than they save (and CI has 2 cores).
torch.set_num_threads(1)
