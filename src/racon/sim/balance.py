"""Static balance of the humanoid: where the centre of mass is against the feet."""

from __future__ import annotations

import mujoco
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from racon.sim.humanoid import FEET

CONTACT_HEIGHT_M = 0.01  # foot-box corners this close to the floor count as support


def support_margin(model: mujoco.MjModel, data: mujoco.MjData) -> float:
    """Distance (m) of the centre of mass inside the feet's support polygon; negative outside.

    Needs positions and ``subtree_com`` (mj_kinematics then mj_comPos, or mj_forward).
    """
    corners = []
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    for foot in FEET:
        g = model.geom(foot).id
        rot = data.geom_xmat[g].reshape(3, 3)
        pts = data.geom_xpos[g] + (signs * model.geom_size[g]) @ rot.T
        corners.extend(pts[pts[:, 2] < CONTACT_HEIGHT_M, :2])
    if len(corners) < 3:
        return -1.0
    try:
        hull = ConvexHull(np.array(corners))
    except QhullError:  # all corners on a line: no area to stand on
        return -1.0
    com = data.subtree_com[1, :2]
    return float(-np.max(hull.equations[:, :2] @ com + hull.equations[:, 2]))
