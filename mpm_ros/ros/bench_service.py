"""Measure the service-call overhead of ``~/suggest_postures`` beyond its time budget.

Starts the node in a subprocess on a private domain (as ``mpm-demo`` does), then makes N calls
from another process over DDS and reports, per call:

* overhead = wall time of the call as the client sees it - ``time_budget``;
* outside the search = wall time - the search's own ``elapsed_s`` (request set-up, posture
  reports, publications, JSON, DDS round trip).

Usage: ``python -m mpm_ros.ros.bench_service [--calls 20] [--budget 0.5] [--workers 1]``
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import json
import statistics
import sys
import threading
import time

from mpm_ros.ros.clients import private_domain
from mpm_ros.ros.demo_client import DISCOVERY_TIMEOUT_S, NODE, node_process


def build_parser() -> argparse.ArgumentParser:
    """Command-line options."""
    parser = argparse.ArgumentParser(prog='bench_service', description=__doc__.split('\n')[0])
    parser.add_argument('--calls', type=int, default=20)
    parser.add_argument('--budget', type=float, default=0.5, help='time_budget, s')
    parser.add_argument('--workers', type=int, default=1)
    return parser


def _percentile(values: Sequence[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def measure(calls: int, budget: float) -> tuple[list[float], list[float], int]:
    """Call the service ``calls`` times; (overheads, outside-search times, failures)."""
    import rclpy
    from std_srvs.srv import Trigger

    rclpy.init()
    node = rclpy.create_node('mpm_bench')
    try:
        client = node.create_client(Trigger, f'{NODE}/suggest_postures')
        threading.Thread(target=rclpy.spin, args=(node,), daemon=True).start()
        if not client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT_S):
            raise RuntimeError(f'{NODE} did not appear')
        client.call(Trigger.Request(), timeout_sec=60.0)  # warm-up: robot, problem, workers
        overheads: list[float] = []
        outside: list[float] = []
        failures = 0
        for _ in range(calls):
            start = time.monotonic()
            response = client.call(Trigger.Request(), timeout_sec=60.0)
            wall = time.monotonic() - start
            if response is None:
                raise RuntimeError('a call timed out')
            doc = json.loads(response.message)
            failures += int(not response.success)
            overheads.append(wall - budget)
            if doc.get('elapsed_s') is not None:
                outside.append(wall - doc['elapsed_s'])
        return overheads, outside, failures
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark and print the figures."""
    args = build_parser().parse_args(argv)
    with private_domain(), node_process(args.budget, args.workers):
        overheads, outside, failures = measure(args.calls, args.budget)
    ms = [1000 * v for v in overheads]
    out_ms = [1000 * v for v in outside]
    print(f'{args.calls} calls, time_budget {args.budget} s, {args.workers} worker(s), '
          f'{failures} without a posture')
    print(f'overhead beyond the budget: median {statistics.median(ms):.0f} ms, '
          f'p90 {_percentile(ms, 0.9):.0f} ms, max {max(ms):.0f} ms')
    if out_ms:
        print(f'outside the search:         median {statistics.median(out_ms):.0f} ms, '
              f'p90 {_percentile(out_ms, 0.9):.0f} ms, max {max(out_ms):.0f} ms')
    return 0


if __name__ == '__main__':
    sys.exit(main())
