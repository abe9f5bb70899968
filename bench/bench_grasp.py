"""Grasp cell speed: simulation steps per second, camera frames, the per-pixel median depth of a look, IK, and
seconds per trial.

Uses the mesh library in ``meshes/`` when it holds graspable objects, else exact primitives.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np

from bench import Row
from grasp import cell as cl
from grasp import ik
from grasp.grasp_pose import median_depth
from grasp.perception import OraclePerception
from grasp.trials import Recorder, graspable, populate, run_clutter, run_single
from synthgen.errors import UserError


def _objects() -> tuple[list[cl.SimObject], str]:
    if Path("meshes").is_dir():
        try:
            objs = [o for o in cl.library_objects(Path("meshes")) if graspable(o.primitive, cl.Gripper().stroke)]
        except UserError:  # an unreadable library: fall back to primitives
            objs = []
        if len({o.kind for o in objs}) == 2:
            return objs, "mesh library"
    return [cl.primitive_object("can", "cylinder", (0.033, 0.10)),
            cl.primitive_object("jar", "cylinder", (0.045, 0.08)),
            cl.primitive_object("box", "box", (0.15, 0.07, 0.09)),
            cl.primitive_object("flat", "box", (0.12, 0.09, 0.05))], "primitives"


def _median_depth_row(cell: cl.Cell) -> Row:
    """The per-pixel median of a look's 10 depth frames (30 % holes) by :func:`median_depth` against
    ``np.nanmedian``, which it replaces."""
    rng = np.random.default_rng(3)
    shape = (cell.camera.height, cell.camera.width)
    depths = tuple(np.where(rng.random(shape) < 0.3, 0.0, rng.uniform(0.4, 0.9, shape)).astype(np.float32)
                   for _ in range(10))

    def nanmedian():
        stack = np.stack(depths).astype(np.float64)
        stack[stack <= 0] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # pixels no frame has depth at
            return np.nanmedian(stack, axis=0)

    ms = {}
    for name, fn in (("ours", lambda: median_depth(depths)), ("nanmedian", nanmedian)):
        fn()
        t0 = time.process_time()  # CPU time: one thread either way, and it moves less with the machine's load
        for _ in range(5):
            fn()
        ms[name] = (time.process_time() - t0) / 5 * 1000
    return Row(f"per-pixel median depth of 10 frames, {shape[1]}x{shape[0]}", ms["ours"], "CPU ms",
               f"np.nanmedian: {ms['nanmedian']:.0f} ms ({ms['nanmedian'] / ms['ours']:.1f}x); once per look")


def run() -> list[Row]:
    objects, source = _objects()
    cell = cl.Cell()
    rows = []

    # Physics: five objects resting on the table while the arm holds still, vs an empty cell.
    populate(cell, objects[:5], np.random.default_rng(0), clutter=True)
    t0 = time.perf_counter()
    cell.step(1200)
    loaded = 1200 / (time.perf_counter() - t0)
    cell.reset()
    t0 = time.perf_counter()
    cell.step(1200)
    empty = 1200 / (time.perf_counter() - t0)
    rows.append(Row("sim steps/s, arm + 5 objects", loaded, "steps/s", f"empty cell: {empty:.0f} steps/s; "
                    f"real time needs {1 / cell.time_step:.0f}"))

    # Camera: one RGB-D frame (TinyRenderer) at the ZED VGA size.
    populate(cell, objects[:4], np.random.default_rng(1), clutter=True)
    t0 = time.perf_counter()
    for _ in range(5):
        cell.capture()
    rows.append(Row("RGB-D frame, 672x376", (time.perf_counter() - t0) / 5 * 1000, "ms", "TinyRenderer, CPU"))
    rows.append(_median_depth_row(cell))

    # IK: closed form vs pybullet's iterative solver on the same top-down targets.
    rng = np.random.default_rng(2)
    targets = [cl.top_down_tcp(np.array([*rng.uniform([0.35, -0.25], [0.65, 0.25]), 0.1]), rng.uniform(0, np.pi))
               for _ in range(200)]
    t0 = time.perf_counter()
    sols = [cell.solve_ik(T, cl.HOME_Q) for T in targets]
    ours = (time.perf_counter() - t0) / len(targets) * 1e6
    worst = max(ik.pose_error(cell.tcp_fk(q), T)[0] for q, T in zip(sols, targets))
    c = cell.client
    cell.set_arm(cl.HOME_Q)
    t0 = time.perf_counter()
    theirs_q = [c.calculateInverseKinematics(cell.robot, cell.link["tcp"], T[:3, 3].tolist(),
                                             cl.quat_xyzw(T[:3, :3]), maxNumIterations=100,
                                             residualThreshold=1e-4)[:6] for T in targets]
    theirs = (time.perf_counter() - t0) / len(targets) * 1e6
    their_err = np.median([ik.pose_error(cell.tcp_fk(np.array(q)), T)[0] for q, T in zip(theirs_q, targets)])
    rows.append(Row("IK solve (closed form, 8 branches)", ours, "us",
                    f"pybullet calculateInverseKinematics: {theirs:.0f} us, median error {their_err * 1000:.2f} mm; "
                    f"ours: worst error {worst * 1000:.1e} mm"))

    # Trials with oracle perception.
    perception = OraclePerception()
    t0 = time.perf_counter()
    singles = [run_single(cell, objects[k % len(objects)], [0, k], perception, "none", Recorder(None))[0]
               for k in range(6)]
    per_single = (time.perf_counter() - t0) / len(singles)
    rows.append(Row("single-object trial (oracle)", per_single, "s",
                    f"{sum(a.sim_s for a in singles) / len(singles):.1f} s simulated; {source}; "
                    f"{sum(a.success for a in singles)}/{len(singles)} delivered"))
    t0 = time.perf_counter()
    attempts = run_clutter(cell, objects[:4], 0, "mixed", perception, "zed", 0, Recorder(None))
    rows.append(Row("clutter pick (oracle, zed depth)", (time.perf_counter() - t0) / len(attempts), "s",
                    f"{len(attempts)} attempts for 4 objects"))
    protocol = 120 * per_single + 80 * (time.perf_counter() - t0) / len(attempts)
    rows.append(Row("full protocol estimate (oracle)", protocol / 60, "min", "target: about 20 min for the run"))
    cell.close()
    return rows
