"""Document formats: pure conversions between text / parsed documents and core objects.

No file access here (see :mod:`trackdesigner.io.files`). Every reader validates its input and
raises :class:`~trackdesigner.core.errors.InvalidTrackError` (tracks) or
:class:`~trackdesigner.core.errors.InvalidTrajectoryError` (trajectories) naming the offending
field, e.g. ``gates[3].position[1]``. :func:`finite_json` makes a document JSON-safe (NaN and
infinity become null).
"""

from trackdesigner.io.formats._common import finite_json
from trackdesigner.io.formats.crazyflie_csv import (
    trajectory_from_crazyflie_csv,
    trajectory_to_crazyflie_csv,
)
from trackdesigner.io.formats.flightgoggles import track_from_flightgoggles
from trackdesigner.io.formats.lsy import track_from_lsy_toml
from trackdesigner.io.formats.track_json import (
    TRACK_FORMAT,
    track_from_dict,
    track_from_json_text,
    track_to_dict,
    track_to_json_text,
)
from trackdesigner.io.formats.trajectory_json import (
    TRAJECTORY_FORMAT,
    trajectory_from_dict,
    trajectory_from_json_text,
    trajectory_to_dict,
    trajectory_to_json_text,
)

__all__ = [
    "TRACK_FORMAT",
    "TRAJECTORY_FORMAT",
    "finite_json",
    "track_from_dict",
    "track_from_flightgoggles",
    "track_from_json_text",
    "track_from_lsy_toml",
    "track_to_dict",
    "track_to_json_text",
    "trajectory_from_crazyflie_csv",
    "trajectory_from_dict",
    "trajectory_from_json_text",
    "trajectory_to_crazyflie_csv",
    "trajectory_to_dict",
    "trajectory_to_json_text",
]
