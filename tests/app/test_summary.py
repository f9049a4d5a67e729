"""A flight's crash reasons and outcomes in words (the human printouts; JSON keeps the names)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from trackdesigner.app.summary import contact_advice, crash_words, failure_words
from trackdesigner.core.planning.feasibility import Violation, ViolationKind
from trackdesigner.core.sim.referee import CrashReason
from trackdesigner.core.track.model import Arena


@pytest.mark.parametrize(("reason", "detail", "words"), [
    ("gate_frame", "the frame of G4", "hit the frame of G4"),
    ("obstacle", "pole 2", "hit pole 2"),
    ("ground", "the ground", "hit the ground"),
    ("out_of_bounds", "the arena's bounds", "left the arena's bounds"),
    ("gate_frame", None, "hit a gate's frame"),
    ("obstacle", None, "hit an obstacle"),
    ("ground", None, "hit the ground"),
    ("out_of_bounds", None, "left the track's bounds"),
    (None, None, "crashed"),
    ("lightning", None, "crashed"),
])
def test_crash_words(reason: str | None, detail: str | None, words: str) -> None:
    assert crash_words(reason, detail) == words


def test_every_crash_reason_and_outcome_has_words() -> None:
    from trackdesigner.app.sweep import OUTCOMES

    for key in [r.value for r in CrashReason] + [o for o in OUTCOMES
                                                  if o not in ("finished", "crashed")]:
        words = failure_words(key)
        assert words != key and "_" not in words, key
    assert failure_words("unknown") == "crashed (no reason recorded)"


def _loop_plan(arena: Arena) -> Any:
    from trackdesigner.app.flight import FlightSpec, plan_flight
    from trackdesigner.io.files import load_track

    loop = load_track(Path(__file__).resolve().parents[1] / "data" / "five-gate-loop.json")
    track = replace(loop, closed=False, laps=1, arena=arena)
    return plan_flight(track, FlightSpec(timing_mode="speed", speed_mps=5.0), check=False)


@pytest.mark.parametrize(("arena", "words"), [
    (Arena((-10.0, -10.0, 0.0), (10.0, 10.0, 3.1)),
     "lower Gate3 (gate 3) or raise the arena's ceiling (arena.upper[2] = 3.10 m)"),
    (Arena((-10.0, -10.0, 0.0), (6.1, 10.0, 5.0)),
     "move Gate3 (gate 3) away from the arena's wall at x = 6.10 m (arena.upper[0])"),
])
def test_the_advice_for_the_arena_goes_the_right_way_and_names_the_gate(
        arena: Arena, words: str) -> None:
    """Issue 23: "raise the gates there" was the advice for a ceiling too. A contact at Gate3
    (z 3.0 m, x 6.0 m) is told by the face it comes near."""
    plan = _loop_plan(arena)
    t = float(plan.trajectory.gate_times_s[2])  # Gate3's passage
    contact = Violation(ViolationKind.ARENA, t - 0.01, t + 0.01, 2, 0.1, 0.2, "m")
    advice = contact_advice(contact, plan.track, plan.trajectory)
    assert words in advice and "raise the gates" not in advice
    ground = Violation(ViolationKind.GROUND, t - 0.01, t + 0.01, 2, 0.1, 0.2, "m")
    assert contact_advice(ground, plan.track, plan.trajectory).startswith("raise Gate3 (gate 3)")


def test_a_flight_beyond_the_tilt_limit_is_a_warning() -> None:
    from trackdesigner.app.summary import flight_summary, flight_warnings
    from trackdesigner.io.builtin import default_track

    metrics = {"max_tilt_deg": 47.23, "max_tilt_time_s": 1.719, "tilt_limit_deg": 45.0,
               "tilt_limit_exceeded": True}
    words = "the flight tilted to 47.2 deg at t = 1.72 s, beyond the vehicle's 45 deg tilt limit"
    assert flight_warnings(metrics) == [words]
    assert flight_summary(metrics, default_track())["warnings"] == [words]
    assert flight_warnings({**metrics, "tilt_limit_exceeded": False}) == []
    assert flight_warnings({"max_tilt_deg": 170.0}) == []  # no limit declared
