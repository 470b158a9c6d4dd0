"""Walking a robot's coal shapes: each geometry placed at a configuration, and its local box.

Both pictures of postures use it: the gallery (:mod:`mpm_ros.viz`) meshes each shape, the
``~/posture_markers`` of the node (:mod:`mpm_ros.ros.conversions`) turn each into a marker.
"""

from __future__ import annotations

from collections.abc import Iterator

import coal
import numpy as np
import pinocchio as pin

from mpm_ros.core.types import FloatArray


class PlacedShapes:
    """The geometries of one geometry model (visual or collision), placed by configuration."""

    def __init__(self, model: pin.Model, geom_model: pin.GeometryModel) -> None:
        """Scratch data for ``model`` and ``geom_model``, reused by every :meth:`at`."""
        self.model = model
        self.geom_model = geom_model
        self._data = model.createData()
        self._geom_data = pin.GeometryData(geom_model)

    def at(self, q: FloatArray) -> Iterator[tuple[int, pin.GeometryObject, pin.SE3]]:
        """(index, geometry object, world placement) of every geometry at ``q``.

        The placements are valid until the next call.
        """
        pin.forwardKinematics(self.model, self._data, q)
        pin.updateGeometryPlacements(self.model, self._data, self.geom_model, self._geom_data)
        placements = self._geom_data.oMg
        for index, geometry_object in enumerate(self.geom_model.geometryObjects):
            yield index, geometry_object, placements[index]


def local_box(geometry: coal.CollisionGeometry) -> tuple[FloatArray, FloatArray] | None:
    """The corners (min, max) of a shape's bounding box in its own frame; None when unknown."""
    try:
        geometry.computeLocalAABB()
        box = geometry.aabb_local
        return np.asarray(box.min_, dtype=float), np.asarray(box.max_, dtype=float)
    except (AttributeError, RuntimeError, TypeError):
        return None
