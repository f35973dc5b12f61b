"""A DDS domain of its own for each test that talks over DDS: each pytest-xdist worker draws
from its own block of domain ids (1–199: never the default domain 0, nor the doctests'
201, 202 and 203), so no two tests running at once ever share a domain, and a test's robot side
never answers another test's robot.

Examples:
    >>> a, b = fresh_domain(), fresh_domain()
    >>> 1 <= a < b <= 199
    True
"""

from __future__ import annotations

import itertools
import os

__all__ = ["fresh_domain"]

_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
_WORKERS = max(int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")), _WORKER + 1)
_BLOCK = 199 // _WORKERS
_START = 1 + _BLOCK * _WORKER
_COUNT = itertools.count()


def fresh_domain() -> int:
    """A DDS domain id no test running beside this one uses (a worker's tests run one after
    the other, so a worker that has used its whole block starts it again)."""
    return _START + next(_COUNT) % _BLOCK
