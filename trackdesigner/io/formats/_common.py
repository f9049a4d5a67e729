"""Validation helpers shared by the format readers (every failure names its document path),
and :func:`finite_json`, the one "NaN -> None" of the JSON the package answers with.

The helpers take the exception class to raise (``InvalidTrackError`` or
``InvalidTrajectoryError``; both have the ``(path, reason)`` signature) so the track and the
trajectory readers report errors the same way.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from typing import Any, Literal, overload

import numpy as np

from trackdesigner.core.errors import InvalidTrackError
from trackdesigner.core.track.model import check_finite

# Text documents larger than this are refused before parsing (a track of 1,000 gates is ~200 kB).
MAX_TEXT_CHARS = 20_000_000
# Trajectories are bigger: 100,000 segments of degree 7 take ~56 MB of JSON or ~40 MB of CSV.
MAX_TRAJECTORY_CHARS = 200_000_000

# An exception class with the (path, reason) constructor of InvalidTrackError.
ErrorType = Callable[[str, str], Exception]


def finite_json(value: Any) -> Any:
    """``value`` ready for JSON, which has no NaN or infinity: non-finite floats become None,
    recursively through dicts, lists and tuples (tuples become lists)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    return value


def join(path: str, key: str | int) -> str:
    """``path`` extended by a key (``a.b``) or an index (``a[3]``)."""
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def type_name(value: object) -> str:
    """A JSON-flavoured name of ``value``'s type, for error messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, str):
        return "string"
    if isinstance(value, Mapping):
        return "object"
    if isinstance(value, list | tuple):
        return "array"
    return type(value).__name__


def number(path: str, value: object, limit: float, err: ErrorType = InvalidTrackError) -> float:
    """``value`` as a float: a real number (not a boolean or a string), finite, ``|v| <= limit``."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise err(path, f"must be a number, got {type_name(value)}")
    try:
        return check_finite(path, value, limit)
    except InvalidTrackError as exc:
        if err is InvalidTrackError:
            raise
        raise err(exc.path, exc.reason) from None


def integer(path: str, value: object, low: int, high: int,
            err: ErrorType = InvalidTrackError) -> int:
    """An integer in ``[low, high]``; an integral float such as ``2.0`` is accepted (JSON Schema
    2020-12 treats 2.0 as an integer too), a fractional one or a boolean is refused."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise err(path, f"must be an integer, got {type_name(value)}")
    if isinstance(value, float | np.floating):
        if not np.isfinite(value) or value != int(value):
            raise err(path, f"must be an integer, got {value!r}")
    if not low <= value <= high:
        shown = f"{value:g}" if abs(value) < 1e15 else "a huge number"  # type: ignore[operator]  # numpy: abs() -> object
        raise err(path, f"must be {low}-{high}, got {shown}")
    return int(value)


def mapping(path: str, value: object, err: ErrorType = InvalidTrackError) -> Mapping[str, Any]:
    """``value`` if it is an object (dict) with string keys."""
    if not isinstance(value, Mapping):
        raise err(path, f"must be an object, got {type_name(value)}")
    for key in value:
        if not isinstance(key, str):
            raise err(path, f"keys must be strings, got {key!r}")
    return value


def check_keys(path: str, doc: Mapping[str, Any], allowed: Iterable[str],
               required: Iterable[str] = (), err: ErrorType = InvalidTrackError) -> None:
    """Refuse unknown keys (by name, in sorted order) and missing required keys."""
    allowed_set = set(allowed)
    for key in sorted(k for k in doc if k not in allowed_set):
        raise err(join(path, key), f"unknown key (allowed: {', '.join(sorted(allowed_set))})")
    for key in required:
        if key not in doc:
            raise err(join(path, key), "missing required key")


def array(path: str, value: object, max_len: int, err: ErrorType = InvalidTrackError,
          min_len: int = 0) -> list[Any]:
    """``value`` as a list (JSON array, tuple or 1-D numpy array), length checked before any
    element is looked at so that huge documents are refused fast."""
    if isinstance(value, np.ndarray):
        value = list(value)
    if not isinstance(value, list | tuple):
        raise err(path, f"must be an array, got {type_name(value)}")
    if len(value) > max_len:
        raise err(path, f"at most {max_len} items, got {len(value)}")
    if len(value) < min_len:
        raise err(path, f"needs at least {min_len} item{'s' if min_len > 1 else ''}")
    return list(value)


@overload
def vector(path: str, value: object, length: Literal[3], limit: float,
           err: ErrorType = ...) -> tuple[float, float, float]: ...
@overload
def vector(path: str, value: object, length: Literal[4], limit: float,
           err: ErrorType = ...) -> tuple[float, float, float, float]: ...
@overload
def vector(path: str, value: object, length: int, limit: float,
           err: ErrorType = ...) -> tuple[float, ...]: ...


def vector(path: str, value: object, length: int, limit: float,
           err: ErrorType = InvalidTrackError) -> tuple[float, ...]:
    """Exactly ``length`` finite numbers within ``limit``."""
    if isinstance(value, np.ndarray):
        value = list(value)
    if not isinstance(value, list | tuple):
        raise err(path, f"must be an array of {length} numbers, got {type_name(value)}")
    if len(value) != length:
        raise err(path, f"must have {length} numbers, got {len(value)}")
    return tuple(number(join(path, i), x, limit, err) for i, x in enumerate(value))


def numbers(path: str, value: object, length: int, limit: float,
            err: ErrorType = InvalidTrackError) -> np.ndarray:
    """Like :func:`vector` but returns a float array, with a fast path for long clean rows."""
    if isinstance(value, list) and len(value) == length and all(
            type(x) is float or (type(x) is int and -limit <= x <= limit) for x in value):
        row = np.array(value, dtype=float)
        if np.all(np.isfinite(row)) and np.all(np.abs(row) <= limit):
            return row
    return np.array(vector(path, value, length, limit, err), dtype=float)
