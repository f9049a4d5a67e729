"""Reading vehicle parameter files (the file side of :mod:`trackdesigner.core.vehicle.params`)."""

from __future__ import annotations

import json
from pathlib import Path

from trackdesigner.core.errors import InvalidVehicleError
from trackdesigner.core.vehicle.params import PRESETS, Vehicle, get_vehicle, vehicle_from_dict


def load_vehicle(name_or_path: str | Path) -> Vehicle:
    """A preset by name (``"racer"``, ``"cf21B_500"``, ``"crazyflie"``, ...), else a vehicle
    read from a .json file.

    The file holds one JSON object with the keys documented in
    :mod:`trackdesigner.core.vehicle.params`.
    A missing or unreadable file, bad JSON, or bad content raises InvalidVehicleError naming
    the file.
    """
    if isinstance(name_or_path, str) and name_or_path in PRESETS:
        return get_vehicle(name_or_path)
    path = Path(name_or_path)
    if path.suffix.lower() != ".json":
        raise InvalidVehicleError(
            f"{str(name_or_path)!r} is neither a known vehicle ({', '.join(sorted(PRESETS))}) "
            "nor a .json file")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InvalidVehicleError(f"{path}: vehicle file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidVehicleError(f"{path}: cannot read vehicle file: {exc}") from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InvalidVehicleError(
            f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from None
    try:
        return vehicle_from_dict(doc)
    except InvalidVehicleError as exc:
        raise InvalidVehicleError(f"{path}: {exc}") from None
