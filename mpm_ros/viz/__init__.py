"""Pictures of postures (matplotlib, the ``[viz]`` extra); it imports the core only.

:mod:`~mpm_ros.viz.camera` is the view, :mod:`~mpm_ros.viz.meshing` the faces of coal shapes,
:mod:`~mpm_ros.viz.scene` one panel's drawing, :mod:`~mpm_ros.viz.grid` the figure of panels,
:mod:`~mpm_ros.viz.gallery` the pictures of a run.
"""

from mpm_ros.viz.gallery import configuration, cost_label, load_note, render_result
from mpm_ros.viz.grid import default_columns, render_postures

__all__ = ['configuration', 'cost_label', 'default_columns', 'load_note', 'render_postures',
           'render_result']
