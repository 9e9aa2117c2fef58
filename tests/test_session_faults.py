"""When a session's --inject faults fire (groundstation/session_faults.py), without a session."""

from __future__ import annotations

import pytest

from netcatch.groundstation.session_faults import FaultSchedule, parse_injections


def fire_times(schedule: FaultSchedule, episodes: int, polls_per_s: float) -> list[tuple[str, int, float]]:
    """Poll the schedule through `episodes` episodes of 10 s at `polls_per_s`: (fault, episode, time) as fired."""
    fired = []
    steps = int(10.0 * polls_per_s)
    for episode in range(episodes):
        for i in range(steps + 1):
            t = i / polls_per_s
            fired += [(fault, episode, t) for fault in schedule.due(episode, t)]
    return fired


def test_each_injection_fires_once_in_an_episode_of_its_own_in_the_order_given():
    fired = fire_times(FaultSchedule(["kill-evader@2", "link-drop@1-3", "kill-switch@0.5"], 0, False), 4, 100.0)
    assert [(f, e) for f, e, _ in fired] == [("kill-evader", 0), ("link-drop", 1), ("kill-switch", 2)]
    assert fired[0][2] == pytest.approx(2.0) and 1.0 <= fired[1][2] <= 3.0 and fired[2][2] == pytest.approx(0.5)


def test_every_episode_fires_each_injection_in_every_episode():
    fired = fire_times(FaultSchedule(["mocap-dropout@1", "kill-estimator@4"], 0, True), 3, 50.0)
    assert [(f, e) for f, e, _ in fired] == [(f, e) for e in range(3) for f in ("mocap-dropout", "kill-estimator")]


def test_drawn_times_depend_on_the_seed_and_not_on_how_often_the_schedule_is_asked():
    specs = ["link-drop@0-9", "kill-evader@0-9"]
    slow = [(f, e, round(t, 1)) for f, e, t in fire_times(FaultSchedule(specs, 7, True), 3, 10.0)]
    fast = [(f, e, round(t, 1)) for f, e, t in fire_times(FaultSchedule(specs, 7, True), 3, 1000.0)]
    assert [(f, e) for f, e, _ in slow] == [(f, e) for f, e, _ in fast]
    for (_, _, t_slow), (_, _, t_fast) in zip(slow, fast, strict=True):
        assert t_slow == pytest.approx(t_fast, abs=0.11)  # the same draws, seen at 10 Hz or 1 kHz
    other = fire_times(FaultSchedule(specs, 8, True), 3, 1000.0)
    assert [round(t, 1) for *_, t in other] != [t for *_, t in fast]


@pytest.mark.parametrize("spec", ["kill-evader", "unknown@1", "link-drop@3-1", "link-drop@-1", "link-drop@x"])
def test_a_malformed_injection_is_refused_with_the_faults_named(spec):
    with pytest.raises(ValueError, match=r"FAULT@SECONDS or FAULT@LO-HI.*kill-switch"):
        parse_injections([spec])
