"""Suite-wide settings: small hypothesis runs by default, a deep profile on demand.

    pytest                                    # the default profile: few examples, fast on 2 cores
    pytest --hypothesis-profile=deep -m ""    # many examples, slow cases included
"""

import os

import torch
from hypothesis import HealthCheck, settings

settings.register_profile("default", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("deep", max_examples=500, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

# The tests run on small images, where threads cost more than they save (and CI has 2 cores).
torch.set_num_threads(1)
