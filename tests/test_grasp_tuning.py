"""Honest detector thresholds for grasping: how ``grasp tune`` scores a threshold, and ``grasp eval`` refusing
thresholds that belong to another checkpoint, are missing, or were tuned on the seed being evaluated."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from grasp.perception import Label, Seen
from grasp.scenery import Scenery
from grasp.tuning import best_threshold, matches, weights_key
from synthgen.atomic import write_json
from synthgen.cli import main
from grasp_fixtures import _cache  # noqa: F401 (pytest fixtures)


def test_matches_count_faces_by_iou_with_labels_of_their_shape():
    box = np.array([100.0, 80.0, 60.0, 30.0, 10.0])
    can = np.array([200.0, 80.0, 40.0, 30.0, 0.0])
    labels = [Label("rectangle", box, 1.0), Label("ellipse", can, 1.0), Label("ellipse", can + [80, 0, 0, 0, 0], 1.0)]
    seen = [Seen("rectangle", box + [2, 0, 0, 0, 0], 0.9, 10),      # on the box: IoU 0.94
            Seen("rectangle", box + [0, 60, 0, 0, 0], 0.5, 10),     # nothing there
            Seen("ellipse", can + [30, 0, 0, 0, 0], 0.8, 10)]       # off the can by 3/4 of its width
    assert matches(seen, labels, "rectangle") == (1, 1, 0)
    assert matches(seen, labels, "ellipse") == (0, 1, 2)
    assert matches([], labels, "ellipse") == (0, 0, 2)


def test_best_threshold_takes_the_highest_f1_and_the_higher_of_ties():
    counts = {0.1: np.array([9, 9, 1]), 0.2: np.array([9, 1, 1]), 0.3: np.array([9, 1, 1]), 0.4: np.array([5, 0, 5])}
    t, f1 = best_threshold(counts)
    assert t == 0.3 and f1 == pytest.approx(18 / 20)


@pytest.fixture
def fake_weights(tmp_path):
    path = tmp_path / "best.pt"
    path.write_bytes(b"not read before the thresholds are checked")
    return path


def _eval(tmp_path, weights, *extra):
    return CliRunner().invoke(main, ["grasp", "eval", "--perception", "detector", "--weights", str(weights),
                                     "--library", str(tmp_path / "none"), "--out", str(tmp_path / "grasp"), *extra])


def _assert_one_line(result, needle):
    assert result.exit_code == 2, result.output
    assert result.output.startswith("error: ") and result.output.count("\n") == 1 and needle in result.output


def test_eval_without_thresholds_says_to_tune_first(tmp_path, fake_weights):
    _assert_one_line(_eval(tmp_path, fake_weights), "synthgen grasp tune --weights")
    assert not (tmp_path / "grasp").exists()


def test_eval_refuses_a_tuning_seed_and_another_checkpoints_thresholds(tmp_path, fake_weights):
    tuning = {"weights": weights_key(fake_weights), "tuning_seeds": [1000, 1001], "conf": {"ellipse": 0.3,
              "rectangle": 0.1}, "f1": {"ellipse": 0.9, "rectangle": 0.8}, "scenery": Scenery.make().describe()}
    write_json(tmp_path / "grasp" / "tuning.json", tuning)
    _assert_one_line(_eval(tmp_path, fake_weights, "--seed", "1001"), "one of the tuning seeds")
    write_json(tmp_path / "grasp" / "tuning.json", {**tuning, "weights": "/elsewhere/best.pt:1:2"})
    _assert_one_line(_eval(tmp_path, fake_weights), "tuned for another checkpoint")
    write_json(tmp_path / "grasp" / "tuning.json", {**tuning, "scenery": {"table_photos": ["x.jpg"], "distractors": []}})
    _assert_one_line(_eval(tmp_path, fake_weights), "other table photos")
    assert sorted(p.name for p in (tmp_path / "grasp").iterdir()) == ["tuning.json"]
