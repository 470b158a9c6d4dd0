"""A reduced soak (``mpm_ros.tools.soak``): many short requests against a node in its process."""

from mpm_ros.ros.node import EXECUTOR_THREADS
from mpm_ros.tools.soak import soak

REQUESTS = 40
# The obstacle moves every 10 requests: after the first, three more problems are built and kept
# (the cache holds 4; none is evicted within 40 requests). Measured with the compiled SQP loop
# (each problem holds pinocchio Data, collision GeometryData, the kernel's own and the loop's
# buffers): 53 MB over the 40 alone, 70-72 MB beside another test worker; without obstacle
# changes 6 MB over 120 requests. A leak of a problem per request would exceed this over 40
# requests (40 x ~17 MB), as would a message's of a few MB per request.
RSS_GROWTH_MB = 100.0


def test_forty_short_requests_all_answered_without_growth():
    report = soak(requests=REQUESTS, budget=0.1, workers=1, burst=0, vary=10,
                  namespace='soak_test')
    print('\n'.join(report.lines()))
    assert report.answered == REQUESTS, report.errors
    # Every failure is the budget's, never the node's: no feasible posture in 0.1 s is fine.
    assert all(kind.startswith('no feasible posture') for kind in report.errors), report.errors
    start, warm, end = report.start, report.warm, report.end
    assert start is not None and warm is not None and end is not None
    # The first request loads the working set (the problem, its solver, the executor's first
    # threads): growth counts from there.
    assert end.rss_mb - warm.rss_mb < RSS_GROWTH_MB
    assert end.fds - warm.fds <= 2
    # The executor's thread pool grows lazily, to EXECUTOR_THREADS threads at most (the first
    # request has started two of them).
    assert end.threads - warm.threads <= EXECUTOR_THREADS - 2
    assert end.threads - start.threads <= EXECUTOR_THREADS
    assert end.children == start.children
    assert report.exit_status == 0 and report.children_left == 0
