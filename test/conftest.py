"""Session-wide ROS 2 isolation: a private domain on the loopback, and a writable home.

Set before any test module imports rclpy, and inherited by every node the tests start in a
subprocess (they pass ``dict(os.environ, ...)``), so concurrent test runs on one machine never
discover each other's nodes. Under pytest-xdist (``make test`` runs ``-n auto``) every worker
is a session of its own and reserves its own domain here, so tests running at the same time in
two workers never see each other's nodes either (the namespaces of one module's nodes only
keep them apart within a worker). Nothing else is shared between workers: the operator pages
listen on a free port (``port:=0``), files go to ``tmp_path``, and each worker builds its own
session fixtures (a :class:`~mpm_ros.core.search.Search` and its pool); a module runs whole on
one worker (``--dist loadscope``), so its fixtures (a node, a page, a cluster) are built once.
"""

from contextlib import ExitStack
import os
from pathlib import Path
import tempfile

import pytest

from mpm_ros.core.search import Search
from mpm_ros.ros.clients import private_domain

_reservation = ExitStack()
# The modules whose tests take longest (measured with --durations), started first: under
# ``--dist loadscope`` each module runs whole on one worker (its module fixtures built once),
# and the others fill the other workers meanwhile. Any module not named keeps its place after.
LONGEST_FIRST = ('test_operator_browser.py', 'test_node_process.py', 'test_node.py',
                 'test_workspace.py', 'test_operator.py', 'test_faults.py', 'test_referee.py',
                 'test_strategies.py', 'test_budget.py')


def pytest_configure(config: pytest.Config) -> None:
    """Reserve a ROS domain for this session (this xdist worker) and point logs at a scratch.

    The domain_coordinator reservation is a bound port per domain id, so two processes never
    hold the same id: the xdist controller's (which runs no test) and each worker's differ.
    """
    # The reservation is a bound local TCP port: held until the session ends.
    _reservation.enter_context(private_domain(required=True))
    os.environ.pop('ROS_STATIC_PEERS', None)
    scratch = Path(tempfile.mkdtemp(prefix='mpm_ros_test_'))
    if not os.environ.get('HOME') or not os.path.isdir(os.environ['HOME']):
        os.environ['HOME'] = str(scratch)
    os.environ.setdefault('ROS_LOG_DIR', str(scratch / 'ros_log'))


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Order the modules longest first (:data:`LONGEST_FIRST`), each module's tests kept."""
    def rank(item: pytest.Item) -> int:
        name = item.path.name
        return LONGEST_FIRST.index(name) if name in LONGEST_FIRST else len(LONGEST_FIRST)
    items.sort(key=rank)  # stable: file order within a rank and within each module


def pytest_unconfigure(config: pytest.Config) -> None:
    """Release the domain."""
    _reservation.close()


@pytest.fixture(scope='session')
def search():
    """One search for the session (per xdist worker): its problems and worker pool are shared.

    Building the default robot's problem and spawning a worker (imports, the problem again)
    cost about 2 s of CPU; the tests that use this fixture only run searches on it. A test that
    kills workers or needs a pool of its own makes its own :class:`Search`.
    """
    instance = Search()
    yield instance
    instance.close()
