"""Array types and the layout of a floating-base configuration, shared by the whole package.

A configuration q (size nq) starts with the floating base, position then unit quaternion
(x, y, z, w), followed by one coordinate per actuated joint; a tangent vector v or step dx (size
nv) starts with the base's 6 velocity coordinates (linear, angular), then one per joint.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

BASE_NQ = 7  # q[:7]: base position (m) and orientation quaternion (x, y, z, w)
BASE_NV = 6  # v[:6]: base linear (m/s) and angular (rad/s) velocity, or a step of them
BASE_POSITION = slice(0, 3)
BASE_ORIENTATION = slice(3, BASE_NQ)
SPATIAL_DIM = 6  # a 6D vector: a twist or pose error (linear, angular), a wrench (force, moment)
