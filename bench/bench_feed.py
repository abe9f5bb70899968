"""Where the feed loop's ``REST_PX`` stands: how far a tracked centre strays from its window's median (the
at-rest test of :meth:`grasp.feed.Watcher.at_rest`) for a still object, a landing one and a slid one.
Oracle perception: what the scene itself moves, with no detector jitter.

And where ``DROP_HEIGHT`` and ``MIN_SLIDE_TIPPING_DEG`` stand: how often the demo library's slenderest can
falls over when dropped, and how often a can tips when slid, alone on the bare table.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from bench import Row
from grasp import cell as cl
from grasp.clutter import yawed
from grasp.feed import DROP_HEIGHT, MIN_SLIDE_TIPPING_DEG, REST_PX, SLIDE_SPEED, Watcher
from grasp.perception import OraclePerception
from grasp.trials import protocol_objects, rest_poses, tipping_angle_deg

ROOT = Path(__file__).resolve().parents[1]
YAWS = np.linspace(0.0, 2.0, 3)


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


def _fell(cell: cl.Cell, obj: cl.SimObject, drop_m: float, speed: float = 0.0) -> int:
    """In how many of ``YAWS`` the object, set down upright from ``drop_m`` (then pushed at ``speed``), ends
    over on its side."""
    T_rest = rest_poses(obj.primitive, cell.gripper.stroke)[0][0]
    fell = 0
    for yaw in YAWS:
        cell.reset()
        T = yawed(T_rest, yaw, (0.45, 0.0), drop_m)
        uid = cell.add_object(obj, T)
        if speed:
            cell.settle(0.3)
            cell.client.resetBaseVelocity(uid, [speed, 0.0, 0.0], [0.0, 0.0, 0.0])
        cell.settle(1.5)
        fell += abs((cell.object_pose(uid)[:3, :3] @ T[:3, :3].T)[2, 2]) < 0.9
    return fell


def _topple_rows(cell: cl.Cell) -> list[Row]:
    from synthgen.meshes import load_library
    from synthgen.meshes.demo import demo

    meshes = ROOT / "meshes"
    with tempfile.TemporaryDirectory() as tmp:
        if not (meshes.is_dir() and load_library(meshes)):
            meshes = Path(tmp) / "meshes"
            demo(meshes)
        by = {o.name: o for o in protocol_objects(meshes, cell.gripper.stroke)[0]}
        tips = {n: min(tipping_angle_deg(o.primitive, T) for T, _ in rest_poses(o.primitive, cell.gripper.stroke))
                for n, o in by.items()}
        n = len(YAWS)
        drink = by["energy_drink"]
        rows = [Row("energy drink dropped from 5 cm: fell over", _fell(cell, drink, 0.05), f"of {n}",
                    f"from DROP_HEIGHT's highest, {100 * DROP_HEIGHT[1]:.0f} cm: {_fell(cell, drink, DROP_HEIGHT[1])} of {n}")]
        speeds = np.linspace(*SLIDE_SPEED, 3)
        for name in ("soup_can", "coffee_cup"):
            fell = sum(_fell(cell, by[name], 0.002, v) for v in speeds)
            rows.append(Row(f"{name} slid at {SLIDE_SPEED[0]}-{SLIDE_SPEED[1]} m/s: tipped over", fell,
                            f"of {n * len(speeds)}", f"tipping angle {tips[name]:.1f} deg; slid only from "
                            f"MIN_SLIDE_TIPPING_DEG = {MIN_SLIDE_TIPPING_DEG:.0f} deg"))
    return rows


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
    rows += _topple_rows(cell)
    cell.close()
    return rows
