"""mpm_ros: Max-sigma-Min posture suggestions for legged robots.

The core (everything but :mod:`mpm_ros.node`, :mod:`mpm_ros.conversions` and the demo client)
imports no rclpy, so it can be used as a plain Python library.
"""

__version__ = '0.1.0'
