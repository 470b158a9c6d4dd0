"""The posture engine as a plain Python library: it imports no rclpy, matplotlib or dask.

Nothing here imports :mod:`mpm_ros.ros`, :mod:`mpm_ros.viz` or :mod:`mpm_ros.tools`.
"""
