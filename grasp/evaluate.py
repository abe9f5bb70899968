"""``synthgen grasp eval``: the whole protocol for one perception/depth-noise setting -- single objects, dense
clutter and the feed (handover) loop -- resumable, then the report.

Each trial's attempts are stored as ``OUT/<setting>/records/<trial>.json`` (atomically, with the key
of the setting that made them), so a killed run starts again at the first missing trial; a failure's
image strip goes to ``OUT/<setting>/failures/``. At the end the report and ``trials.csv`` are written
over every setting found in ``OUT`` -- run the command once per setting to fill the table.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from grasp.camera import DEPTH_NOISE_MODELS
from grasp.cell import Cell
from grasp.feed import feed_plan, run_feed
from grasp.perception import (DEFAULT_WEIGHTS, PERCEPTION_MODES, DetectorPerception, OraclePerception,
                              detection_threads)
from grasp.report import write_failure_strip, write_report
from grasp.scenery import Scenery
from grasp.trials import (Recorder, check_layout, clutter_seed, protocol_objects, protocol_plan, run_clutter, run_single,
                          side_camera, single_seed)
from grasp.tuning import load_tuning, weights_key
from synthgen import atomic
from synthgen.errors import UserError
from synthgen.progress import progress

PROTOCOL_VERSION = 7  # 2: dense clutter, scenery, tuned thresholds; 3: tilted tops, slide; 4: glossy refit;
#                       5: feed looks that move nothing are no attempts, feed takes fresh faces first;
#                       6: off-centre box grasps, blocked grasps not tried, spilled detections refit, wall bands
#                          opened, wrist links checked, guesses under the thresholds;
#                       7: a face's own rim no neighbour to its lift, a lying can's grasp aimed at its middle,
#                          a shallow grip beside the usual one, a lid with no depth located from its wall, feed
#                          objects put down off the hand's way to the handover pose and a still look (guesses
#                          too) once all appeared, no guess retried where a grasp failed


def setting_name(perception: str, depth_noise: str, quick: bool, weights: str | Path | None = None,
                 refit: bool = True) -> str:
    """``oracle-zed``, ``detector-none-norefit``, ``classical-none-quick`` (the OpenCV baseline as the detector)..."""
    source = "classical" if perception == "detector" and str(weights) == "classical" else perception
    return f"{source}-{depth_noise}" + ("" if refit else "-norefit") + ("-quick" if quick else "")


#: What a trial's scene depends on: records with these key fields equal drew the same scenes, whatever the setting.
LAYOUT_FIELDS = ("version", "seed", "objects", "quick", "scenery")


def laid_out(out: Path, key: dict) -> set[str]:
    """The trials (``single-000``...) whose scene a record in ``out`` of any setting drew with ``key``'s plan.

    Their layouts fit, so they need no check before the run: a check draws a scene as its trial will
    (a dense pile settles and is test-cleared), and checking every scene of every setting doubled the work.
    """
    want = {k: key.get(k) for k in LAYOUT_FIELDS}
    return {p.stem for p in Path(out).glob("*/records/*.json")
            if {k: json.loads(p.read_text()).get("key", {}).get(k) for k in LAYOUT_FIELDS} == want}


def _done(record_path: Path, key: dict) -> bool:
    """The trial has a record made with ``key`` (a resumed run skips it)."""
    return record_path.is_file() and json.loads(record_path.read_text()).get("key") == key


def eval_(library: str | Path = "meshes", out: str | Path = "runs/grasp", perception: str = "detector",
          depth_noise: str = "none", quick: bool = False, seed: int = 0, weights: str | Path | None = None,
          strips: bool = True, refit: bool = True, tuning: str | Path | None = None,
          backgrounds: str | Path | None = None) -> dict:
    """Run the protocol (or its quick subset) for one setting; write records, strips and the report.

    Detector mode reads its score thresholds from ``tuning`` (default ``OUT/tuning.json``, written by
    :func:`grasp.tuning.tune` on other seeds). ``backgrounds``: a folder of captured table photos for the
    table top (default: procedural tops; :mod:`grasp.scenery`). Returns the setting's summary
    (see :func:`grasp.report.summarise`).
    """
    if perception not in PERCEPTION_MODES:
        raise UserError(f"--perception {perception!r}: choose one of {', '.join(PERCEPTION_MODES)}")
    if depth_noise not in DEPTH_NOISE_MODELS:
        raise UserError(f"--depth-noise {depth_noise!r}: choose one of {', '.join(DEPTH_NOISE_MODELS)}")
    with detection_threads(perception):
        scenery = Scenery.make(backgrounds)
        key = {"version": PROTOCOL_VERSION, "perception": perception, "depth_noise": depth_noise, "seed": seed,
               "quick": quick, "refit": refit, "scenery": scenery.describe()}
        if perception == "detector":
            weights = Path(weights) if weights is not None else DEFAULT_WEIGHTS
            if str(weights) == "classical":
                key["weights"], conf = "classical", None
            elif not weights.is_file():
                raise UserError(f"--weights {weights}: no detector checkpoint there; train one with `make cell-train` "
                                f"or run with --perception oracle")
            else:
                tuned = load_tuning(Path(tuning) if tuning is not None else Path(out) / "tuning.json", weights, seed,
                                    scenery)
                key["weights"], conf = weights_key(weights), tuned["conf"]
                key["thresholds"] = {"conf": conf, "tuning_seeds": tuned["tuning_seeds"], "f1": tuned["f1"]}
            percept = DetectorPerception(weights, conf, refit)
        else:
            percept = OraclePerception(refit)
        cell = Cell()
        objects, notes = protocol_objects(Path(library), cell.gripper.stroke)
        by_name = {o.name: o for o in objects}
        key["objects"] = sorted(f"{o.name}:{o.visual_file.parent.name}" for o in objects)
        plan = protocol_plan(objects, seed, quick)
        folder = Path(out) / setting_name(perception, depth_noise, quick, weights, refit)
        trials = ([("single", i, [name], name, k) for i, (name, k) in enumerate(plan.single)]
                  + [("clutter", i, names, kind, None) for i, (kind, names) in enumerate(plan.clutter)]
                  + [("feed", i, names, "feed", None) for i, names in enumerate(feed_plan(objects, seed, quick))])
        recorder_camera = side_camera() if strips else None
        todo = [t for t in trials if not _done(folder / "records" / f"{t[0]}-{t[1]:03d}.json", key)]
        checked = laid_out(Path(out), key)
        for protocol, index, names, label, placement in todo:  # every layout first: refuse before any trial runs
            if protocol == "feed" or f"{protocol}-{index:03d}" in checked:
                continue  # feed: objects are put down later; one with no free place is counted, not refused
            check_layout(cell, [by_name[n] for n in names], single_seed(seed, label, placement) if protocol == "single"
                         else clutter_seed(seed, index), clutter=protocol == "clutter", scenery=scenery)
        for protocol, index, names, label, placement in progress(todo, total=len(todo),
                                                                   desc=f"grasp {folder.name}", unit="trial"):
            record_path = folder / "records" / f"{protocol}-{index:03d}.json"
            recorder = Recorder(recorder_camera)
            t0 = time.perf_counter()
            extra = {}
            if protocol == "single":
                attempts = run_single(cell, by_name[label], single_seed(seed, label, placement), percept, depth_noise,
                                      recorder, index, scenery)
            elif protocol == "clutter":
                attempts = run_clutter(cell, [by_name[n] for n in names], index, label, percept, depth_noise,
                                       seed, recorder, scenery)
                extra["redrawn_piles"] = cell.redrawn_piles
            else:
                attempts, extra["feed"] = run_feed(cell, [by_name[n] for n in names], index, percept, depth_noise, seed,
                                                   recorder, scenery)
            for a in attempts:
                if not a.success and strips:
                    write_failure_strip(folder / "failures" / f"{protocol}-{index:03d}-{a.attempt}.png", recorder, a)
            atomic.write_json(record_path, {"key": key, "protocol": protocol, "index": index, "objects": names,
                                            "group_kind": by_name[label].kind if protocol == "single" else label,
                                            "attempts": [a.to_json() for a in attempts], **extra,
                                            "wall_s": time.perf_counter() - t0})
        cell.close()
        return write_report(Path(out), notes=notes, current=folder.name, key=key,
                            trials={f"{protocol}-{index:03d}" for protocol, index, *_ in trials})
