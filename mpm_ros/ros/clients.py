"""For programs that talk to the node: a private ROS domain, and polling for a condition.

Used by ``mpm-demo``, ``mpm-soak``, the service benchmark and the tests. Nothing here imports
rclpy: a client imports it after :func:`private_domain` has set the environment.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
import contextlib
import os
import time

POLL_PERIOD_S = 0.01


@contextlib.contextmanager
def private_domain(required: bool = False) -> Iterator[None]:
    """Reserve a ROS domain no other program on this machine uses, on the loopback.

    The domain id is held (a bound local TCP port, ``domain_coordinator``) until the block
    ends; ``ROS_DOMAIN_ID`` and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` are set for this
    process and the ones it starts. Without ``domain_coordinator`` (a plain install) the
    environment's domain is kept, unless ``required`` (ImportError then).
    """
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    try:
        from domain_coordinator import domain_id
    except ImportError:
        if required:
            raise
        yield
        return
    with domain_id() as reserved:
        os.environ['ROS_DOMAIN_ID'] = str(reserved)
        yield


def wait_until(predicate: Callable[[], object], timeout: float,
               period_s: float = POLL_PERIOD_S) -> bool:
    """Poll ``predicate`` every ``period_s`` until it is true (True) or ``timeout`` s pass."""
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(period_s)
    return True
