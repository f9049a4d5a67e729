"""The race track: ``model`` (gates, start pose, laps, validated on construction), ``edits``
(the designer's track edits as pure ``Track -> Track`` functions) and ``checks`` (warnings about
a valid track, e.g. a gate's frame reaching into the ground)."""

from trackdesigner.core.track.model import Gate, StartPose, Track

__all__ = ["Gate", "StartPose", "Track"]
