"""trajectory@1 JSON and Crazyflie CSV: round trips, compatibility, named errors."""

from __future__ import annotations

import copy
import io
import json
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from trackdesigner.core.errors import InvalidOptionError, InvalidTrajectoryError
from trackdesigner.core.planning.trajectory import Trajectory
from trackdesigner.io.formats.crazyflie_csv import (
    HEADER,
    trajectory_from_crazyflie_csv,
    trajectory_to_crazyflie_csv,
)
from trackdesigner.io.formats.trajectory_json import (
    TRAJECTORY_FORMAT,
    trajectory_from_dict,
    trajectory_from_json_text,
    trajectory_to_dict,
    trajectory_to_json_text,
)


def random_trajectory(seed: int, degree: int = 7, segments: int = 4,
                      cost: float = float("nan")) -> Trajectory:
    rng = np.random.default_rng(seed)
    durations = rng.uniform(0.1, 3.0, segments)
    scales = 10.0 ** rng.uniform(-6, 3, (1, 1, degree + 1))  # a wide range of magnitudes
    coef = rng.normal(size=(segments, 3, degree + 1)) * scales
    yaw = rng.normal(size=(segments, degree + 1))
    gate_times = np.cumsum(durations)[: segments - 1]
    return Trajectory(durations, coef, gate_times, yaw, cost)


def assert_same(a: Trajectory, b: Trajectory) -> None:
    np.testing.assert_array_equal(a.durations_s, b.durations_s)
    np.testing.assert_array_equal(a.coefficients, b.coefficients)
    np.testing.assert_array_equal(a.yaw_coefficients, b.yaw_coefficients)
    np.testing.assert_array_equal(a.gate_times_s, b.gate_times_s)


# ---- JSON ---------------------------------------------------------------------------------

@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 12), st.integers(1, 6))
def test_json_round_trip_is_exact(seed: int, degree: int, segments: int) -> None:
    traj = random_trajectory(seed, degree, segments, cost=1.25)
    doc = trajectory_to_dict(traj)
    assert doc["format"] == TRAJECTORY_FORMAT and doc["degree"] == degree
    assert_same(trajectory_from_dict(doc), traj)
    back = trajectory_from_json_text(trajectory_to_json_text(traj))
    assert_same(back, traj)
    assert back.cost == 1.25


def test_json_cost_and_yaw_optional() -> None:
    traj = random_trajectory(1)
    doc = trajectory_to_dict(traj)
    assert "cost" not in doc  # NaN: not written
    del doc["yaw"]
    back = trajectory_from_dict(doc)
    assert np.isnan(back.cost) and not back.yaw_coefficients.any()


def test_json_refuses_to_write_non_finite() -> None:
    traj = random_trajectory(2)
    coef = traj.coefficients.copy()
    coef[1, 2, 3] = np.inf
    with pytest.raises(InvalidTrajectoryError) as info:
        trajectory_to_dict(Trajectory(traj.durations_s, coef, traj.gate_times_s))
    assert info.value.path == "coefficients[1][2][3]"


def _set(keys: tuple[Any, ...], value: object) -> Callable[[dict[str, Any]], None]:
    def mutate(doc: dict[str, Any]) -> None:
        target: Any = doc
        for k in keys[:-1]:
            target = target[k]
        target[keys[-1]] = value
    return mutate


def _delete(key: str) -> Callable[[dict[str, Any]], None]:
    return lambda doc: doc.pop(key)


JSON_BAD: list[tuple[str, Callable[[dict[str, Any]], None], str]] = [
    ("wrong format", _set(("format",), "trackdesigner/track@1"), "format"),
    ("unknown key", _set(("colour",), 1), "colour"),
    ("missing degree", _delete("degree"), "degree"),
    ("missing gate_times", _delete("gate_times"), "gate_times"),
    ("fractional degree", _set(("degree",), 7.5), "degree"),
    ("negative degree", _set(("degree",), -1), "degree"),
    ("huge degree", _set(("degree",), 21), "degree"),
    ("huge int degree", _set(("degree",), 10**400), "degree"),
    ("bool degree", _set(("degree",), True), "degree"),
    ("no durations", _set(("durations",), []), "durations"),
    ("zero duration", _set(("durations", 1), 0.0), "durations[1]"),
    ("string duration", _set(("durations", 0), "1.0"), "durations[0]"),
    ("nan duration", _set(("durations", 2), float("nan")), "durations[2]"),
    ("too few segments", lambda d: d["coefficients"].pop(), "coefficients"),
    ("two axes", lambda d: d["coefficients"][0].pop(), "coefficients[0]"),
    ("short axis", lambda d: d["coefficients"][0][1].pop(), "coefficients[0][1]"),
    ("string coefficient", _set(("coefficients", 0, 1, 2), "x"), "coefficients[0][1][2]"),
    ("bool coefficient", _set(("coefficients", 2, 0, 0), False), "coefficients[2][0][0]"),
    ("inf coefficient", _set(("coefficients", 3, 2, 7), float("inf")), "coefficients[3][2][7]"),
    ("coefficients not array", _set(("coefficients",), {"a": 1}), "coefficients"),
    ("yaw rows", lambda d: d["yaw"].pop(), "yaw"),
    ("yaw entry", _set(("yaw", 1, 4), None), "yaw[1][4]"),
    ("decreasing gate times", _set(("gate_times", 1), 0.0), "gate_times[1]"),
    ("gate time after the end", _set(("gate_times", 2), 1e5), "gate_times[2]"),
    ("negative gate time", _set(("gate_times", 0), -1.0), "gate_times[0]"),
    ("string cost", _set(("cost",), "cheap"), "cost"),
]


@pytest.mark.parametrize(("mutate", "path"), [(m, p) for _, m, p in JSON_BAD],
                         ids=[c[0] for c in JSON_BAD])
def test_json_bad_documents_name_the_field(mutate: Callable[[dict[str, Any]], None],
                                           path: str) -> None:
    doc = copy.deepcopy(trajectory_to_dict(random_trajectory(3, cost=2.0)))
    mutate(doc)
    with pytest.raises(InvalidTrajectoryError) as info:
        trajectory_from_dict(doc)
    assert info.value.path == path, str(info.value)


@pytest.mark.parametrize("doc", [[], None, "x"])
def test_json_non_object(doc: object) -> None:
    with pytest.raises(InvalidTrajectoryError, match="must be an object"):
        trajectory_from_dict(doc)


def test_json_syntax_error() -> None:
    with pytest.raises(InvalidTrajectoryError, match="not valid JSON"):
        trajectory_from_json_text('{"degree": 7,')


# ---- Crazyflie CSV ------------------------------------------------------------------------

def test_csv_header_and_layout() -> None:
    traj = random_trajectory(4, degree=5, segments=3)
    text = trajectory_to_crazyflie_csv(traj)
    lines = text.splitlines()
    assert lines[0] == HEADER and len(lines) == 4 and text.endswith("\n")
    assert HEADER.startswith("Duration,x^0,x^1,") and HEADER.endswith(",yaw^6,yaw^7")
    data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, usecols=range(33))
    np.testing.assert_array_equal(data[:, 0], traj.durations_s)
    np.testing.assert_array_equal(data[:, 1:7], traj.coefficients[:, 0])  # x^0..x^5
    np.testing.assert_array_equal(data[:, 7:9], 0.0)  # zero-padded x^6, x^7
    np.testing.assert_array_equal(data[:, 17:23], traj.coefficients[:, 2])  # z^0..z^5
    np.testing.assert_array_equal(data[:, 25:31], traj.yaw_coefficients)  # yaw, radians


def _horner(p: np.ndarray, t: float) -> float:
    """uav_trajectory.py's Polynomial.eval: p in ascending powers."""
    x = 0.0
    for c in p[::-1]:
        x = x * t + c
    return x


def test_csv_evaluates_like_uav_trajectory_loader() -> None:
    traj = random_trajectory(5, degree=7, segments=3)
    data = np.loadtxt(io.StringIO(trajectory_to_crazyflie_csv(traj)), delimiter=",",
                      skiprows=1, usecols=range(33))
    for s, row in enumerate(data):
        tau = 0.37 * row[0]
        t = traj.segment_start_times_s[s] + tau
        ours = traj.evaluate(np.array([t]))[0]  # (a scalar t trips core's _locate: reported)
        theirs = [_horner(row[1 + 8 * a: 9 + 8 * a], tau) for a in range(3)]
        np.testing.assert_allclose(ours, theirs, rtol=1e-12, atol=1e-9)
        yaw = traj.yaw(np.array([t]))[0][0]
        assert yaw == pytest.approx(_horner(row[25:33], tau), rel=1e-12, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 7), st.integers(1, 6))
def test_csv_round_trip(seed: int, degree: int, segments: int) -> None:
    traj = random_trajectory(seed, degree, segments)
    back = trajectory_from_crazyflie_csv(trajectory_to_crazyflie_csv(traj),
                                         gate_times=traj.gate_times_s)
    assert back.degree == 7
    np.testing.assert_array_equal(back.durations_s, traj.durations_s)
    np.testing.assert_array_equal(back.coefficients[:, :, : degree + 1], traj.coefficients)
    np.testing.assert_array_equal(back.coefficients[:, :, degree + 1:], 0.0)
    np.testing.assert_array_equal(back.yaw_coefficients[:, : degree + 1], traj.yaw_coefficients)
    np.testing.assert_array_equal(back.gate_times_s, traj.gate_times_s)
    t = np.linspace(0.0, traj.duration_s, 23)
    np.testing.assert_allclose(back.evaluate(t), traj.evaluate(t), rtol=1e-13, atol=1e-9)


def test_csv_default_gate_times_empty() -> None:
    text = trajectory_to_crazyflie_csv(random_trajectory(6))
    assert trajectory_from_crazyflie_csv(text).gate_times_s.shape == (0,)
    with pytest.raises(InvalidTrajectoryError, match=r"gate_times\[0\]"):
        trajectory_from_crazyflie_csv(text, gate_times=[1e6])


@pytest.mark.parametrize("degree", [8, 9, 11])
def test_csv_refuses_degree_above_7(degree: int) -> None:
    with pytest.raises(InvalidOptionError, match=rf"at most 7.*degree {degree}"):
        trajectory_to_crazyflie_csv(random_trajectory(7, degree=degree))


def _csv_with(row: int, col: int, value: str) -> str:
    lines = trajectory_to_crazyflie_csv(random_trajectory(8, segments=3)).splitlines()
    cells = lines[row].split(",")
    cells[col] = value
    lines[row] = ",".join(cells)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(("text", "path"), [
    ("", "header"),
    ("\n\n", "header"),
    (HEADER + "\n", "row 1"),
    (HEADER.replace("yaw^0", "psi^0") + "\n1," + ",".join(["0"] * 32) + "\n", "header"),
    (HEADER.rsplit(",", 1)[0] + "\n", "header"),
    (_csv_with(2, 4, "abc"), "row 2, column x^3"),
    (_csv_with(1, 0, "0"), "row 1, column Duration"),
    (_csv_with(3, 0, "-1.5"), "row 3, column Duration"),
    (_csv_with(1, 32, "nan"), "row 1, column yaw^7"),
    (_csv_with(2, 9, "inf"), "row 2, column y^0"),
    (_csv_with(3, 20, "1e400"), "row 3, column z^3"),
    (_csv_with(2, 5, ""), "row 2, column x^4"),
    (_csv_with(1, 5, "1,2"), "row 1"),
    ("\n".join(_csv_with(1, 1, "0").splitlines()[:2]) + ",0\n", "row 1"),
])
def test_csv_malformed_rows_named(text: str, path: str) -> None:
    with pytest.raises(InvalidTrajectoryError) as info:
        trajectory_from_crazyflie_csv(text)
    assert info.value.path == path, str(info.value)


def test_csv_tolerates_crlf_bom_and_blank_lines() -> None:
    traj = random_trajectory(9)
    text = "\ufeff" + trajectory_to_crazyflie_csv(traj).replace("\n", "\r\n\r\n")
    assert_same(trajectory_from_crazyflie_csv(text, gate_times=traj.gate_times_s), traj)


def test_json_and_csv_documents_are_plain_json() -> None:
    doc = trajectory_to_dict(random_trajectory(10, cost=3.0))
    assert json.loads(json.dumps(doc, allow_nan=False)) == doc
