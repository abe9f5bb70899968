"""The grasp report: ``report.md`` (tables beside the paper's figures), ``trials.csv`` and failure strips.

``OUT/`` holds one folder per setting (``oracle-none``, ``detector-zed``, ...) with its trial records;
the report and the CSV cover every setting found there, so runs with different flags add up to one
comparison.
"""

from __future__ import annotations

import csv
import io
import json
import math
import platform
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from grasp.trials import FAILURE_REASONS, Attempt, Recorder, group_succeeded
from synthgen import atomic
from synthgen.errors import warn
from synthgen.pictures import write_png

#: What the paper reports for its real UR5 cell (the issue's reading of its figures).
PAPER = {"single_trials": 120, "clutter_groups": 20, "clutter_succeeded": 18,
         "note": "UR5, Robotiq 3-finger gripper, ZED camera; the two clutter failures came from depth "
                 "errors on glossy surfaces"}
CSV_FIELDS = ("setting", "protocol", "group", "group_kind", "attempt", "object", "success", "reason", "detail",
              "position_error_mm", "yaw_error_deg", "grasp_x_m", "grasp_y_m", "n_seen", "sim_s", "wall_s")
STRIP_HEIGHT = 192


# --------------------------------------------------------------------------------------------------
# Failure strips


def _caption(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    cv2.rectangle(out, (0, 0), (out.shape[1], 18), (0, 0, 0), -1)
    cv2.putText(out, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def failure_strip(recorder: Recorder, attempt: Attempt) -> np.ndarray:
    """One row of images of a failed attempt: what the camera saw (detections drawn), then its phases."""
    from detector.detect import Detection, draw  # the paper's Fig. 1 colours

    panels = []
    if attempt.attempt in recorder.looks:
        bgr, seen = recorder.looks[attempt.attempt]
        drawn = draw(bgr, [Detection(s.shape, s.rbox, s.score) for s in seen])
        scale = STRIP_HEIGHT / drawn.shape[0]
        panels.append(_caption(cv2.resize(drawn, (round(drawn.shape[1] * scale), STRIP_HEIGHT)),
                               f"seen: {len(seen)}"))
    for phase, image in recorder.frames.get(attempt.attempt, []):
        scale = STRIP_HEIGHT / image.shape[0]
        panels.append(_caption(cv2.resize(image, (round(image.shape[1] * scale), STRIP_HEIGHT)), phase))
    strip = np.hstack(panels) if panels else np.zeros((STRIP_HEIGHT, 256, 3), np.uint8)
    footer = np.zeros((40, strip.shape[1], 3), np.uint8)
    lines = (f"{attempt.protocol} {attempt.group}, attempt {attempt.attempt}: {attempt.object or '(no object)'}"
             f" -- {attempt.reason}", attempt.detail)
    for k, text in enumerate(lines):
        cv2.putText(footer, text, (4, 15 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (80, 200, 255), 1, cv2.LINE_AA)
    return np.vstack([strip, footer])


def write_failure_strip(path: Path, recorder: Recorder, attempt: Attempt) -> None:
    write_png(path, failure_strip(recorder, attempt))


# --------------------------------------------------------------------------------------------------
# Summaries


def _records(folder: Path) -> list[dict]:
    return [json.loads(p.read_text()) for p in sorted((folder / "records").glob("*.json"))]


#: The parts of a trial record's key that make two settings' results comparable: the same protocol version,
#: seed and objects, so the same placements and clutter groups (perception and depth noise are the setting).
PLAN_FIELDS = ("version", "seed", "objects")


def _plan(key: dict) -> dict:
    return {k: key.get(k) for k in PLAN_FIELDS}


def select_records(out: Path, current: str, key: dict, trials: set[str]) -> tuple[dict[Path, list[dict]], list[str]]:
    """The records the report covers, by setting folder, and a note for each left out.

    The current setting keeps the records of its trials made with ``key`` (a record of an earlier plan --
    another seed, library or --quick -- stays on disk but out of the report); another setting keeps the
    records made on the same plan (:data:`PLAN_FIELDS`), and is left out, with a note, when it has none.
    """
    selected, notes = {}, []
    for folder in sorted(p for p in out.iterdir() if (p / "records").is_dir()):
        records = _records(folder)
        if folder.name == current:
            keep = [r for r in records if r.get("key") == key and f"{r['protocol']}-{r['index']:03d}" in trials]
        else:
            keep = [r for r in records if _plan(r.get("key", {})) == _plan(key)]
        if keep:
            selected[folder] = keep
        stale = len(records) - len(keep)
        if stale and folder.name == current:
            notes.append(f"{folder}: {stale} trial record(s) of an earlier run of this setting on another plan "
                         f"(another seed, --quick or mesh library) are not trials of this run; delete them from "
                         f"{folder / 'records'} to tidy up")
        elif stale:
            notes.append(f"{folder}: {stale} of its {len(records)} trial records were made with another seed, "
                         "protocol version or mesh library than this run; re-run that setting with the same flags "
                         "to compare it here")
    return selected, notes


def summarise(folder: Path, records: list[dict]) -> dict:
    """Counts of one setting (its trial ``records``): single picks, clutter groups, failure classes, time."""
    single = [r for r in records if r["protocol"] == "single"]
    clutter = [r for r in records if r["protocol"] == "clutter"]
    feed = [r for r in records if r["protocol"] == "feed"]
    feed_attempts = [Attempt(**a) for r in feed for a in r["attempts"]]
    single_attempts = [Attempt(**a) for r in single for a in r["attempts"]]
    clutter_attempts = [Attempt(**a) for r in clutter for a in r["attempts"]]
    per_object: dict[str, list[int]] = {}
    for r in single:
        ok = sum(a["success"] for a in r["attempts"])
        entry = per_object.setdefault(r["objects"][0], [0, 0, r["group_kind"]])
        entry[0] += ok
        entry[1] += 1
    groups = []
    for r in clutter:
        attempts = [Attempt(**a) for a in r["attempts"]]
        groups.append({"index": r["index"], "kind": r["group_kind"], "objects": r["objects"],
                       "attempts": len(attempts), "delivered": sum(a.success for a in attempts),
                       "succeeded": group_succeeded(attempts, len(r["objects"])),
                       "failures": [a.reason for a in attempts if not a.success]})
    unreachable = sum(a.reason == "unreachable" for a in single_attempts)
    errors = [a.position_error_mm for a in single_attempts + clutter_attempts + feed_attempts
              if not math.isnan(a.position_error_mm)]
    return {
        "setting": folder.name,
        "key": records[0]["key"] if records else {},
        "single_trials": len(single_attempts),
        "single_success": sum(a.success for a in single_attempts),
        "single_in_reach": len(single_attempts) - unreachable,
        "per_object": per_object,
        "clutter_groups": len(groups),
        "clutter_succeeded": sum(g["succeeded"] for g in groups),
        "clutter_attempts": len(clutter_attempts),
        "clutter_picks": sum(a.success for a in clutter_attempts),
        "redrawn_piles": sum(r.get("redrawn_piles", 0) for r in clutter),
        "feed_episodes": len(feed),
        "feed_appeared": sum(r["feed"]["appeared"] for r in feed),
        "feed_delivered": sum(r["feed"]["delivered"] for r in feed),
        "feed_attempts": len(feed_attempts),
        "failures_feed": Counter(a.reason for a in feed_attempts if not a.success),
        "feed": [{"index": r["index"], "objects": r["objects"], **r["feed"],
                  "failures": [a.reason for a in map(lambda a: Attempt(**a), r["attempts"]) if not a.success]}
                 for r in feed],
        "groups": groups,
        "failures_single": Counter(a.reason for a in single_attempts if not a.success),
        "failures_clutter": Counter(a.reason for a in clutter_attempts if not a.success),
        "median_position_error_mm": float(np.median(errors)) if errors else float("nan"),
        "wall_s": sum(r["wall_s"] for r in records),
        "sim_s": sum(a.sim_s for a in single_attempts + clutter_attempts + feed_attempts),
        "trials": len(records),
    }


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100.0 * k / n:.1f} %)" if n else "-"


def _table(headers, rows) -> list[str]:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines + [""]


def setting_line(key: dict) -> str:
    """What a setting ran with, in words: evaluation seed, refit, and where the detector's thresholds came from."""
    parts = [f"Evaluation seed {key.get('seed', '?')}", f"box tops {'refit from depth' if key.get('refit', True) else 'as perceived (no refit)'}"]
    tuned = key.get("thresholds")
    if tuned:
        conf = ", ".join(f"{shape} {t:.2f}" for shape, t in tuned["conf"].items())
        parts.append(f"detector thresholds {conf}, tuned on seeds {', '.join(map(str, tuned['tuning_seeds']))} "
                     f"(F1 of seen faces on the tuning seeds, not held out: "
                     f"{', '.join(f'{v:.3f}' for v in tuned['f1'].values())})")
    return "; ".join(parts) + "."


def per_object_table(summaries: list[dict]) -> list[str]:
    """Single-object deliveries per object (rows) and setting (columns)."""
    names = sorted({(name, kind) for s in summaries for name, (_, _, kind) in s["per_object"].items()})
    if not names:
        return []
    rows = [(name, kind, *(_pct(*s["per_object"][name][:2]) if name in s["per_object"] else "-" for s in summaries))
            for name, kind in names]
    return ["## Single objects, per object and setting", ""] + _table(("object", "kind", *(s["setting"] for s in summaries)), rows)


def render_report(summaries: list[dict], notes: list[str], left_out: list[str] = ()) -> str:
    lines = ["# Grasp trials in the simulated UR5 cell", "",
             "Protocol of the paper: single objects (12 objects, 6 cylinders and 6 boxes, x 10 random reachable "
             "placements) and dense clutter (20 piles of 3-5 objects: 6 cylinder-only, 6 box-only, 8 mixed; "
             "touching, stacked and leaning, settled by pybullet; a group succeeds when every object is delivered "
             "with no failed attempt), and the feed loop (objects put down one at a time at random moments while "
             "the robot works, one slid across the table; tracked on the live stream, grasped once at rest, "
             "delivered to the handover pose; the person puts nothing down on the arm's way there, and once "
             "all have appeared a still look may grasp faces found under the thresholds). Each trial's table is "
             "a captured or procedural top with 1-3 distractors and its own light. Pybullet UR5 built from its DH "
             "parameters, a two-finger Robotiq-style gripper (see `grasp/gripper.py` for why not the 3-finger), "
             "a ZED-like RGB-D camera rendered by TinyRenderer; grasp centre from the detected face's centre "
             "pixel and registered depth (median over 10 frames); a box's top face (both perception modes) is "
             "then refit from depth -- the pixels on the top plane connected to the centre pixel, their "
             "minimum-area rectangle on that plane -- so the grasp yaw and size do not take the detector's "
             "rbox angle error (`grasp.grasp_pose.refit_top_face`; the detection is kept when depth shows "
             "too little); a `-norefit` setting keeps the perceived outline instead, to show what the detector "
             "alone contributes; a can's lid with no depth (glossy) takes its height from the can's wall. "
             "The planner keeps fingers, palm and wrist links clear of every point the depth shows, grasps a "
             "box off-centre or less deep when no usual grasp is clear, raises the approach and the lift until "
             "the arm's arcs to and from the handover pose pass over everything the depth shows, and tries no "
             "grasp that would hit (`grasp.grasp_pose.plan_grasp`). Detector score thresholds are chosen by "
             "`synthgen grasp tune` on tuning seeds whose scenes are never evaluated (each setting below names "
             "its seeds); a face found only under them is grasped when no confident face can be, and its "
             "attempt's detail says \"a guess\".",
             "",
             "## Summary beside the paper", ""]
    rows = [("paper (real cell)", f"{PAPER['single_trials']} picks", "-",
             f"{PAPER['clutter_succeeded']}/{PAPER['clutter_groups']}", "-", "-", "-")]
    for s in summaries:
        rows.append((s["setting"], _pct(s["single_success"], s["single_trials"]),
                     _pct(s["single_success"], s["single_in_reach"]),
                     f"{s['clutter_succeeded']}/{s['clutter_groups']}",
                     _pct(s["clutter_picks"], s["clutter_attempts"]), _pct(s["feed_delivered"], s["feed_appeared"]),
                     f"{s['wall_s'] / 60:.1f} min"))
    lines += _table(("setting", "single picks", "in-reach single picks", "clutter groups", "clutter attempts",
                     "feed: objects delivered", "run time"), rows)
    lines += [f"Paper: {PAPER['note']}.", ""]
    lines += per_object_table(summaries)
    for s in summaries:
        lines += [f"## {s['setting']}", "", setting_line(s["key"]), "", "### Single objects", ""]
        lines += _table(("object", "kind", "delivered"),
                        [(name, kind, _pct(ok, n)) for name, (ok, n, kind) in sorted(s["per_object"].items())])
        lines += ["### Clutter groups", ""]
        lines += _table(("group", "kind", "objects", "attempts", "delivered", "result", "failures"),
                        [(g["index"], g["kind"], ", ".join(g["objects"]), g["attempts"],
                          f"{g['delivered']}/{len(g['objects'])}", "ok" if g["succeeded"] else "FAILED",
                          ", ".join(g["failures"]) or "-") for g in s["groups"]])
        lines += [f"Settled piles drawn again because even exact perception found no way to take them apart: "
                  f"{s['redrawn_piles']} (beside the {s['clutter_groups']} used; see `grasp/clutter.py`).", ""]
        lines += ["### Feed: objects put down while the robot works, one slid across the table", ""]
        lines += _table(("episode", "objects", "appeared", "delivered", "slid", "failures"),
                        [(e["index"], ", ".join(e["objects"]), e["appeared"], e["delivered"],
                          "-" if e.get("slid_object", "-") == "-" else
                          f"{e['slid_object']} ({'delivered' if e.get('slid_delivered') else 'not delivered'})",
                          ", ".join(e["failures"]) or "-") for e in s["feed"]])
        lines += ["### Failure classes", ""]
        lines += _table(("class", "single", "clutter", "feed"),
                        [(r, s["failures_single"].get(r, 0), s["failures_clutter"].get(r, 0),
                          s["failures_feed"].get(r, 0)) for r in FAILURE_REASONS])
        per_trial = s["wall_s"] / s["trials"] if s["trials"] else float("nan")
        lines += [f"Median grasp-centre error {s['median_position_error_mm']:.2f} mm. Run time {s['wall_s']:.0f} s "
                  f"of trials ({per_trial:.2f} s per trial, {s['sim_s']:.0f} s simulated) on "
                  f"{platform.machine()} CPU.", ""]
    if notes:
        lines += ["## Objects left out", ""] + [f"- {n}" for n in notes] + [""]
    if left_out:
        lines += ["## Left out: trial records of another plan", ""] + [f"- {n}" for n in left_out] + [""]
    return "\n".join(lines)


def write_report(out: Path, notes: list[str], current: str, key: dict, trials: set[str]) -> dict:
    """Write ``report.md`` and ``trials.csv`` over the settings in ``out`` run on the same plan as ``current``
    (made with ``key``, trials named ``trials``; see :func:`select_records`); the summary of ``current``."""
    selected, left_out = select_records(out, current, key, trials)
    summaries = [summarise(folder, records) for folder, records in selected.items()]
    if left_out:
        warn(f"{out / 'report.md'} leaves out the trial records of another plan in {len(left_out)} setting "
             "folder(s); its last section says which")
    atomic.write_text(out / "report.md", render_report(summaries, notes, left_out))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for folder, records in selected.items():
        for r in records:
            for a in r["attempts"]:
                writer.writerow({"setting": folder.name, **a})
    atomic.write_text(out / "trials.csv", buf.getvalue())
    return next(s for s in summaries if s["setting"] == current)
