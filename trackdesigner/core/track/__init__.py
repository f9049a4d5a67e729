"""The race track: ``model`` (gates, start pose, laps, validated on construction) and ``edits``
(the designer's track edits as pure ``Track -> Track`` functions)."""

from trackdesigner.core.track.model import Gate, StartPose, Track

__all__ = ["Gate", "StartPose", "Track"]
