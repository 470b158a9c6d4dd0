"""mpm_ros: Max-sigma-Min posture suggestions for legged robots.

The core (:mod:`mpm_ros.core`) imports no rclpy, so it can be used as a plain Python library;
:mod:`mpm_ros.ros` is the ROS 2 layer, :mod:`mpm_ros.viz` the pictures, :mod:`mpm_ros.tools` the
command-line tools.
"""

__version__ = '0.1.0'
