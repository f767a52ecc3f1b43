"""Film strips (the paper's Fig. 1 and Fig. 5): the simulated character beside the
retrieved reference it follows, rendered offscreen by MuJoCo, a few moments per course
segment, in one PNG.

The reference is drawn in orange 1.2 m from the character along its line of travel, and
the camera looks at both from the side, so the two poses stand side by side.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from racon.eval.courses import segments
from racon.motion import quat
from racon.sim.humanoid import load_model

PANEL_PX = 320
GHOST_RGBA = (1.0, 0.55, 0.15, 1.0)


def beside(qpos: np.ndarray, ref_qpos: np.ndarray, offset_m: float = 1.2) -> np.ndarray:
    """The reference pose moved to ``offset_m`` behind the character (along its heading),
    keeping the reference's own height and orientation."""
    out = ref_qpos.astype(np.float64).copy()
    yaw = quat.yaw(qpos[None, 3:7].astype(np.float64))[0]
    out[:2] = qpos[:2] - offset_m * np.array([np.cos(yaw), np.sin(yaw)])
    return out


def moments(database: np.ndarray, alive: np.ndarray, per_segment: int = 3) -> list[int]:
    """Steps of one episode (database (T,), alive (T,)) to show: evenly spread inside each
    segment, only while the episode lives."""
    picks = []
    for _, lo, hi in segments(database[:, None]):
        live = [t for t in range(lo, hi) if alive[t]]
        if live:
            idx = np.linspace(0, len(live) - 1, per_segment + 2)[1:-1].round().astype(int)
            picks += [live[i] for i in idx]
    return picks


def render_strip(
    qpos: np.ndarray, ref_qpos: np.ndarray, steps: list[int], labels: list[str], out: Path
) -> Path:
    """One panel per step of (T, 35) character and reference poses, labelled, to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    model = load_model()
    data, ghost = mujoco.MjData(model), mujoco.MjData(model)
    renderer = mujoco.Renderer(model, PANEL_PX, PANEL_PX)
    option = mujoco.MjvOption()
    perturb = mujoco.MjvPerturb()
    camera = mujoco.MjvCamera()
    images = []
    for t in steps:
        data.qpos[:] = qpos[t]
        ghost.qpos[:] = beside(qpos[t], ref_qpos[t])
        mujoco.mj_forward(model, data)
        mujoco.mj_forward(model, ghost)
        yaw = quat.yaw(qpos[None, t, 3:7].astype(np.float64))[0]
        camera.lookat[:] = (qpos[t, :3] + ghost.qpos[:3]) / 2
        camera.lookat[2] = 0.9
        camera.distance = 4.0
        camera.elevation = -12.0
        camera.azimuth = np.degrees(yaw) - 90.0  # from the character's right
        renderer.update_scene(data, camera)
        first = renderer.scene.ngeom
        mujoco.mjv_addGeoms(
            model, ghost, option, perturb, mujoco.mjtCatBit.mjCAT_DYNAMIC, renderer.scene
        )
        for g in range(first, renderer.scene.ngeom):
            renderer.scene.geoms[g].rgba[:] = GHOST_RGBA
        images.append(renderer.render().copy())
    renderer.close()
    fig, axes = plt.subplots(1, len(images), figsize=(2.2 * len(images), 2.6))
    for ax, image, label in zip(np.atleast_1d(axes), images, labels, strict=True):
        ax.imshow(image)
        ax.set_title(label, fontsize=8)
        ax.axis("off")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
