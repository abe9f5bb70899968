"""Where the feed loop's ``REST_PX`` stands: how far a tracked centre strays from its window's median (the
at-rest test of :meth:`grasp.feed.Watcher.at_rest`) for a still object, a landing one and a slid one.

Oracle perception: what the scene itself moves, with no detector jitter.
"""

from __future__ import annotations

import numpy as np

from bench import Row
from grasp import cell as cl
from grasp.clutter import yawed
from grasp.feed import REST_PX, Watcher
from grasp.perception import OraclePerception


def _largest_stray_px(cell: cl.Cell, obj: cl.SimObject, drop_m: float, push=None, frames: int = 30) -> list[float]:
    """Per frame, the largest distance (px) of the track's window centres from its median."""
    cell.reset()
    uid = cell.add_object(obj, yawed(np.eye(4), 0.4, (0.5, -0.1 if push else 0.0), drop_m))
    if push is not None:
        cell.client.resetBaseVelocity(uid, push, [0.0, 0.0, 0.0])
    watcher = Watcher(OraclePerception(), "none", np.random.default_rng(0))
    out = []
    for _ in range(frames):
        watcher.frame(cell)
        tracks = {t.track_id: t for t in watcher.tracker.tracks}
        d = watcher.tracked[0]
        out.append(float(np.max(np.linalg.norm(np.array(tracks[d.track_id].boxes)[:, :2] - d.rbox[:2], axis=1))))
    return out


def run() -> list[Row]:
    cell = cl.Cell()
    can = cl.primitive_object("can", "cylinder", (0.033, 0.10))
    box = cl.primitive_object("box", "box", (0.12, 0.07, 0.05))
    z = float((cell.camera.T_cam_world @ [0.5, 0.0, 0.0, 1.0])[2])
    rows = [Row("1 px on the table at the work area's centre", 1000 * z / cell.camera.K[0, 0], "mm",
                f"fx {cell.camera.K[0, 0]:.0f} px, {z:.3f} m away; REST_PX = {REST_PX} px")]
    landing = _largest_stray_px(cell, can, 0.05)
    slid = _largest_stray_px(cell, box, 0.002, [0.0, 0.8, 0.0])
    rows.append(Row("can dropped from 5 cm: largest stray while it lands", max(landing), "px",
                    f"after 2 s at rest: {max(landing[20:]):.2f} px"))
    rows.append(Row("box slid at 0.8 m/s: largest stray while it slides", max(slid), "px",
                    f"after 2 s at rest: {max(slid[20:]):.2f} px"))
    cell.close()
    return rows
