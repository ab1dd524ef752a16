"""How many examples hypothesis draws per test: the test's own number times ``WIRENET_EXAMPLES``.

    WIRENET_EXAMPLES=20 pytest -m ""     # a deep run: twenty times the examples, slow cases included
"""

import os

FACTOR = max(1, int(os.environ.get("WIRENET_EXAMPLES", "1")))


def examples(count: int) -> int:
    return count * FACTOR
