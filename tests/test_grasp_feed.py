"""The feed (handover) loop: looks that move nothing use up no grasp attempt, a grasp spot that failed
is taken last, as in dense clutter, and the person keeps clear of the arm's way."""

from __future__ import annotations

import numpy as np

from grasp import cell as cl
from grasp import feed, motion
from grasp.perception import OraclePerception
from grasp.trials import Recorder, moved
from grasp_fixtures import _cache, cell  # noqa: F401 (pytest fixtures)


def test_looks_that_move_nothing_use_no_attempt_and_a_face_is_given_up_after_max_looks(cell):
    # A 6 mm coaster: its top lies below MIN_TOP_HEIGHT, so every look at it finds no face with depth and
    # moves nothing. Seed 4 puts the can down 8.3 s after it; counted as attempts, the n + 4 = 6 looks at
    # the coaster ended the episode before the can appeared.
    coaster = cl.primitive_object("coaster", "box", (0.09, 0.09, 0.006), (40, 60, 200))
    can = cl.primitive_object("can", "cylinder", (0.033, 0.10))
    attempts, counts = feed.run_feed(cell, [coaster, can], 0, OraclePerception(), "none", 4, Recorder(None))
    assert counts["appeared"] == 2 and counts["delivered"] == 1, (counts, attempts)
    given_up = [a for a in attempts if not moved(a)]
    assert len(given_up) == 1 and given_up[0].reason == "pose error", attempts
    assert given_up[0].detail.endswith(f"in {feed.MAX_LOOKS} looks")
    assert [a.object for a in attempts if moved(a)] == ["can"]
    assert counts["left_on_table"] == 1 and cell.sim_time < 60.0  # the coaster stays; the episode ended


def test_the_next_attempt_takes_a_fresh_face_before_the_spot_that_failed(cell, monkeypatch):
    # A can too heavy for the grip (34 kg) slips from every grasp. It is taller than the box, so without
    # the failed spot the planner would take it again; with seed 3 the box is at rest by the second look.
    heavy = cl.primitive_object("heavy", "cylinder", (0.033, 0.10), density=1e5)
    box = cl.primitive_object("box", "box", (0.12, 0.07, 0.05), (200, 160, 40))
    monkeypatch.setattr(feed, "MAX_EPISODE_S", 8.0)  # two attempts are enough to tell
    attempts, _ = feed.run_feed(cell, [heavy, box], 0, OraclePerception(), "none", 3, Recorder(None))
    first, second = attempts[:2]
    assert first.object == "heavy" and not first.success, first
    assert second.object == "box" and second.success, second
    assert abs(second.grasp_x_m - first.grasp_x_m) + abs(second.grasp_y_m - first.grasp_y_m) > 0.03


def test_nobody_puts_an_object_down_on_the_hands_way_back_to_the_handover_pose(cell):
    # The hand is low over the table's far corner, about to swing back to the person (an arc around the
    # robot's base): the tall boxes put down meanwhile keep clear of its whole way, so the move touches none.
    box = cl.primitive_object("post", "box", (0.06, 0.06, 0.20), (40, 60, 200))
    cell.reset()
    cell.set_arm(cell.solve_ik(cl.top_down_tcp(np.array([0.60, 0.18, 0.12]), 0.0), cl.HOME_Q))
    person = feed.Person([box] * 8, np.random.default_rng(0), slid=-1)
    for k in range(8):
        person.put_down(cell, k)
    assert len(person.appeared) >= 3
    log = motion.ContactLog()
    motion.move_joints(cell, cl.HOME_Q, log, "carry")
    assert not log.collided(), log.describe(cell)


def test_with_no_free_place_the_person_waits_and_puts_the_object_down_later(cell):
    # A tray covers the whole work area: no free place for the can. The person waits and tries again; once
    # the tray is gone the can appears, and it is counted as put down, not as failed.
    tray = cl.primitive_object("tray", "box", (0.34, 0.50, 0.01), (40, 60, 200))
    can = cl.primitive_object("can", "cylinder", (0.033, 0.10))
    cell.reset()
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.0, 0.0]
    tray_uid = cell.add_object(tray, T)
    person = feed.Person([can], np.random.default_rng(0), slid=-1)
    person.put_down(cell, 0)
    assert not person.appeared and person.waits == {0: 1} and person.failed == 0
    cell.settle(feed.WAIT_S + 0.1)  # tried again: still no place
    assert not person.appeared and person.waits == {0: 2}
    cell.remove_object(tray_uid)
    cell.settle(feed.WAIT_S + 0.1)
    assert len(person.appeared) == 1 and person.failed == 0
    assert cell.placed[person.appeared[0]].obj.name == "can"
