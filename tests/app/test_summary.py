"""A flight's crash reasons and outcomes in words (the human printouts; JSON keeps the names)."""

from __future__ import annotations

import pytest

from trackdesigner.app.summary import crash_words, failure_words
from trackdesigner.core.sim.referee import CrashReason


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
