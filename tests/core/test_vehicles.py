"""Vehicle presets, derived limits, and the dict / file round trips."""

from __future__ import annotations

import json
import math
from dataclasses import fields, replace

import numpy as np
import pytest

from trackdesigner.core.errors import InvalidVehicleError
from trackdesigner.core.vehicle.params import (
    GRAVITY_MPS2,
    PRESET_SOURCES,
    PRESETS,
    Vehicle,
    VehicleLimits,
    get_vehicle,
    vehicle_from_dict,
    vehicle_to_dict,
)
from trackdesigner.io.vehicle_files import load_vehicle


def test_racer_thrust_to_weight_from_parameters() -> None:
    v = get_vehicle("racer")
    expected = 4 * 1.91e-6 * 2200.0**2 / (1.0 * 9.81)
    assert v.thrust_to_weight == pytest.approx(expected, rel=1e-12)
    assert v.thrust_to_weight == pytest.approx(3.77, abs=0.005)
    assert v.max_thrust_n == pytest.approx(4 * 1.91e-6 * 2200.0**2)
    assert v.max_thrust_mps2 == pytest.approx(v.max_thrust_n / v.mass_kg)


def test_racer_matches_flightgoggles_values() -> None:
    v = get_vehicle("racer")
    assert v.mass_kg == 1.0
    assert v.inertia_kg_m2 == (0.0049, 0.0049, 0.0069)
    assert v.arm_length_m == 0.08
    assert v.torque_coefficient_nm_s2 == 2.6e-7
    assert v.motor_time_constant_s == 0.02
    assert v.rotor_inertia_kg_m2 == 6.62e-6
    assert v.drag_coefficient_kg_m == 0.1
    assert v.aero_moment_coefficient_nm_s2 == (0.003, 0.003, 0.003)
    # "about 1.2 g at 11 m/s"
    assert v.drag_coefficient_kg_m * 11.0**2 / v.weight_n == pytest.approx(1.23, abs=0.01)


def test_crazyflie_thrust_to_weight_and_coefficients() -> None:
    v = get_vehicle("crazyflie")
    assert v.thrust_to_weight == pytest.approx(2.25, rel=1e-9)
    assert v.thrust_coefficient_n_s2 == pytest.approx(2.88e-8, rel=2e-3)
    assert v.torque_coefficient_nm_s2 == pytest.approx(7.24e-10, rel=2e-3)
    assert v.mass_kg == 0.027
    expected_w = math.sqrt(2.25 * 0.027 * 9.81 / (4 * v.thrust_coefficient_n_s2))
    assert v.max_rotor_speed_rad_s == pytest.approx(expected_w)
    # centre-to-rotor distance 0.0397 m
    assert np.linalg.norm(v.rotor_positions_m[0]) == pytest.approx(0.0397)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_hover_rotor_speed_carries_the_weight(name: str) -> None:
    v = get_vehicle(name)
    w2 = v.hover_rotor_speed_rad_s**2
    assert 4 * v.thrust_coefficient_n_s2 * w2 == pytest.approx(v.mass_kg * GRAVITY_MPS2)
    wrench = v.allocation_matrix @ np.full(4, w2)
    np.testing.assert_allclose(wrench, [v.weight_n, 0.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_allocation_signs(name: str) -> None:
    v = get_vehicle(name)
    w2 = np.full(4, v.hover_rotor_speed_rad_s**2)
    # rotors 0, 1 at +y: speeding them up rolls positive about x
    _, tx, ty, _ = v.allocation_matrix @ (w2 + np.array([1.0, 1.0, 0.0, 0.0]))
    assert tx > 0 and ty == pytest.approx(0.0, abs=1e-15)
    # rotors 1, 2 at -x: speeding them up pitches positive about y
    _, tx, ty, _ = v.allocation_matrix @ (w2 + np.array([0.0, 1.0, 1.0, 0.0]))
    assert ty > 0 and tx == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_limits_are_consistent(name: str) -> None:
    v = get_vehicle(name)
    lim = v.limits
    assert isinstance(lim, VehicleLimits)
    assert lim.max_thrust_mps2 == pytest.approx(v.thrust_to_weight * GRAVITY_MPS2)
    assert lim.max_tilt_rad == v.max_tilt_rad
    assert lim.max_body_rate_rad_s == min(v.max_body_rates_rad_s[:2])
    assert lim.max_yaw_rate_rad_s == v.max_body_rates_rad_s[2]
    assert lim.max_speed_mps == v.max_speed_mps
    assert lim.tilt_limited == v.tilt_limited == (v.max_tilt_rad < math.pi)
    if v.tilt_limited:  # level flight at the tilt limit leaves thrust headroom
        assert GRAVITY_MPS2 / math.cos(v.max_tilt_rad) < 0.7 * lim.max_thrust_mps2
    # level flight at the speed limit leaves thrust headroom
    assert v.max_speed_mps <= v.level_speed_at_thrust_fraction_mps(0.7)
    # the drag-limited speed at the tilt (or thrust) limit is not below the speed limit
    assert v.max_speed_mps <= v.level_speed_at_max_tilt_mps + 1e-9
    assert all(a > 0 for a in v.max_angular_accel_rad_s2)


def test_racer_speed_limit_from_drag() -> None:
    """No tilt limit: the top speed is where the drag takes all the thrust gravity leaves
    (18.9 m/s); the speed limit is where level flight needs 68 % of the max thrust."""
    v = get_vehicle("racer")
    assert not v.tilt_limited
    top = math.sqrt(math.sqrt(v.max_thrust_n**2 - v.weight_n**2) / v.drag_coefficient_kg_m)
    assert v.level_speed_at_max_thrust_mps == pytest.approx(top)
    assert top == pytest.approx(18.9, abs=0.05)
    assert v.level_speed_at_max_tilt_mps == pytest.approx(top)  # no tilt limit: the thrust's
    assert v.max_speed_mps == pytest.approx(v.level_speed_at_thrust_fraction_mps(0.68), abs=0.05)
    drag = v.drag_coefficient_kg_m * v.max_speed_mps**2
    assert math.hypot(drag, v.weight_n) / v.max_thrust_n == pytest.approx(0.68, abs=0.005)
    # with a tilt limit the speed is the tilt's, where that comes first (the former racer)
    tilted = replace(v, max_tilt_rad=math.radians(67.0))
    expected = math.sqrt(v.weight_n * math.tan(tilted.max_tilt_rad) / v.drag_coefficient_kg_m)
    assert tilted.tilt_limited
    assert tilted.level_speed_at_max_tilt_mps == pytest.approx(expected)
    assert expected == pytest.approx(15.2, abs=0.05)


def test_tilt_limit_up_to_pi() -> None:
    """pi means no tilt limit (the racer, cpc); beyond pi is refused by name; the crazyflie
    keeps its 45 deg (the stock firmware's Euler-angle attitude controller)."""
    assert not get_vehicle("racer").tilt_limited and not get_vehicle("cpc").tilt_limited
    assert get_vehicle("racer").max_tilt_rad == get_vehicle("cpc").max_tilt_rad == math.pi
    cf = get_vehicle("crazyflie")
    assert cf.tilt_limited and cf.max_tilt_rad == pytest.approx(math.radians(45.0))
    assert "firmware" in PRESET_SOURCES["crazyflie"]["max_tilt_rad"]
    v = vehicle_from_dict(_doc() | {"max_tilt_rad": 2.0})  # beyond 90 deg, a limit still
    assert v.tilt_limited and v.limits.tilt_limited
    assert VehicleLimits(20.0, math.pi, 1.0, 1.0, 1.0).tilt_limited is False
    for bad in (math.pi + 1e-9, 4.0):
        with pytest.raises(InvalidVehicleError, match=r"max_tilt_rad.*exceeds pi"):
            vehicle_from_dict(_doc() | {"max_tilt_rad": bad})
        with pytest.raises(InvalidVehicleError, match=r"max_tilt_rad.*exceeds pi"):
            VehicleLimits(20.0, bad, 1.0, 1.0, 1.0)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_value_has_a_source(name: str) -> None:
    sources = PRESET_SOURCES[name]
    names = {f.name for f in fields(Vehicle)} - {"name"}
    assert names <= set(sources)
    assert all(isinstance(s, str) and len(s) > 10 for s in sources.values())


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_dict_round_trip(name: str) -> None:
    v = get_vehicle(name)
    doc = vehicle_to_dict(v)
    assert set(doc) == {f.name for f in fields(Vehicle)}
    assert vehicle_from_dict(doc) == v
    assert vehicle_from_dict(json.loads(json.dumps(doc))) == v


def _doc() -> dict:
    return vehicle_to_dict(get_vehicle("racer"))


def test_optional_keys_default_to_zero() -> None:
    doc = _doc()
    del doc["linear_drag_coefficient_kg_s"], doc["min_rotor_speed_rad_s"]
    v = vehicle_from_dict(doc)
    assert v.linear_drag_coefficient_kg_s == 0.0 and v.min_rotor_speed_rad_s == 0.0


def test_unknown_key_refused_by_name() -> None:
    doc = _doc() | {"wingspan_m": 1.0}
    with pytest.raises(InvalidVehicleError, match="wingspan_m"):
        vehicle_from_dict(doc)


@pytest.mark.parametrize("key", ["mass_kg", "inertia_kg_m2", "name", "max_speed_mps"])
def test_missing_key_refused_by_name(key: str) -> None:
    doc = _doc()
    del doc[key]
    with pytest.raises(InvalidVehicleError, match=rf"missing.*{key}"):
        vehicle_from_dict(doc)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("mass_kg", 0.0),
        ("mass_kg", -1.0),
        ("mass_kg", float("nan")),
        ("mass_kg", float("inf")),
        ("mass_kg", True),
        ("mass_kg", "1.0"),
        ("mass_kg", None),
        ("thrust_coefficient_n_s2", False),
        ("drag_coefficient_kg_m", -0.1),
        ("inertia_kg_m2", [0.1, 0.1]),
        ("inertia_kg_m2", [0.1, 0.1, -0.1]),
        ("inertia_kg_m2", [0.1, True, 0.1]),
        ("inertia_kg_m2", 0.1),
        ("max_body_rates_rad_s", [1.0, float("nan"), 1.0]),
        ("max_tilt_rad", 4.0),
        ("max_rotor_speed_rad_s", 500.0),  # cannot hover
        ("min_rotor_speed_rad_s", 5000.0),
    ],
)
def test_bad_values_refused_naming_the_key(key: str, value: object) -> None:
    doc = _doc()
    doc[key] = value
    with pytest.raises(InvalidVehicleError, match=key):
        vehicle_from_dict(doc)


def test_zero_allowed_for_coefficients() -> None:
    v = vehicle_from_dict(_doc() | {"drag_coefficient_kg_m": 0, "rotor_inertia_kg_m2": 0})
    assert v.drag_coefficient_kg_m == 0.0 and isinstance(v.drag_coefficient_kg_m, float)


def test_not_an_object_refused() -> None:
    with pytest.raises(InvalidVehicleError):
        vehicle_from_dict([1, 2, 3])


def test_name_must_be_a_string() -> None:
    with pytest.raises(InvalidVehicleError, match="name"):
        vehicle_from_dict(_doc() | {"name": 3})


def test_direct_construction_is_validated_and_frozen() -> None:
    v = get_vehicle("racer")
    with pytest.raises(InvalidVehicleError, match="mass_kg"):
        replace(v, mass_kg=-1.0)
    with pytest.raises(AttributeError):
        v.mass_kg = 2.0  # type: ignore[misc]


def test_get_vehicle_unknown_name_lists_known() -> None:
    with pytest.raises(InvalidVehicleError, match=r"crazyflie.*racer"):
        get_vehicle("blimp")


def test_vehicle_limits_validation() -> None:
    with pytest.raises(InvalidVehicleError, match="max_thrust_mps2"):
        VehicleLimits(5.0, 1.0, 1.0, 1.0, 1.0)
    with pytest.raises(InvalidVehicleError, match="max_speed_mps"):
        VehicleLimits(20.0, 1.0, 1.0, 1.0, 0.0)
    with pytest.raises(InvalidVehicleError, match="min_thrust_mps2"):
        VehicleLimits(20.0, 1.0, 1.0, 1.0, 1.0, min_thrust_mps2=10.0)


def test_load_vehicle_preset_and_file(tmp_path) -> None:
    assert load_vehicle("racer") is get_vehicle("racer")
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(vehicle_to_dict(get_vehicle("crazyflie")) | {"name": "mine"}))
    v = load_vehicle(str(path))
    assert v.name == "mine" and v.mass_kg == 0.027
    assert load_vehicle(path) == v


def test_load_vehicle_errors_name_the_file(tmp_path) -> None:
    missing = tmp_path / "nope.json"
    with pytest.raises(InvalidVehicleError, match=r"nope.json"):
        load_vehicle(str(missing))
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InvalidVehicleError, match=r"bad.json.*line 1"):
        load_vehicle(str(bad))
    wrong = tmp_path / "wrong.json"
    wrong.write_text(json.dumps(_doc() | {"mass_kg": -1}))
    with pytest.raises(InvalidVehicleError, match=r"wrong.json.*mass_kg"):
        load_vehicle(str(wrong))
    with pytest.raises(InvalidVehicleError, match="racer"):
        load_vehicle("blimp")


def test_cpc_preset_is_rpg_time_optimal_quad() -> None:
    """uzh-rpg/rpg_time_optimal quads/quad.yaml: 0.85 kg, TWR 3.3, 15/15/0.3 rad/s."""
    import math

    from trackdesigner.core.vehicle.params import PRESET_SOURCES, PRESETS, get_vehicle
    from trackdesigner.server.api.schemas import VEHICLES

    cpc = get_vehicle("cpc")
    assert cpc.mass_kg == 0.85 and cpc.inertia_kg_m2 == (0.001, 0.001, 0.0017)
    assert math.isclose(cpc.arm_length_m * math.sqrt(2.0), 0.15)
    assert math.isclose(cpc.thrust_to_weight, 3.3)
    assert math.isclose(cpc.max_thrust_n / 4.0, 6.879, rel_tol=1e-3)
    assert math.isclose(cpc.torque_coefficient_nm_s2 / cpc.thrust_coefficient_n_s2, 0.05)
    assert cpc.max_body_rates_rad_s == (15.0, 15.0, 0.3)
    assert set(PRESET_SOURCES["cpc"]) == {f for f in vars(cpc) if f != "name"}
    assert "cpc" in PRESETS and "cpc" in VEHICLES


def test_cf21B_500_is_crazyflows_first_principles_drone() -> None:
    """crazyflow 0.4.0's dynamics/first_principles/params.toml [cf21B_500], refit to k w^2:
    the max and the min thrust per rotor exact, the rotor lag the mean of crazyflow's spin-up
    and spin-down time constants at hover, lsy_drone_racing's 50 Hz state interface."""
    v = get_vehicle("cf21B_500")
    assert v.name == "cf21B_500" and v.mass_kg == 0.0434
    assert v.inertia_kg_m2 == (25e-6, 28e-6, 49e-6)
    assert v.arm_length_m == 0.035355 and v.rotor_inertia_kg_m2 == 38.93e-9
    k1, k2 = -3.133427287299859e-7, 4.407354891648379e-10  # rpm2thrust
    rpm_max = v.max_rotor_speed_rad_s * 30.0 / math.pi
    assert k1 * rpm_max + k2 * rpm_max**2 == pytest.approx(0.2, rel=1e-12)  # thrust_max
    assert v.thrust_coefficient_n_s2 * v.max_rotor_speed_rad_s**2 == pytest.approx(0.2)
    assert v.thrust_coefficient_n_s2 * v.min_rotor_speed_rad_s**2 == pytest.approx(
        0.02136263065537499)  # thrust_min
    assert v.thrust_to_weight == pytest.approx(0.8 / (0.0434 * GRAVITY_MPS2))
    assert v.thrust_to_weight == pytest.approx(1.88, abs=0.005)  # issue 24's "about 1.88 g"
    # the hover rotor speed within 1 % of crazyflow's curve (15,900 rpm)
    rpm_hover = (-k1 + math.sqrt(k1 * k1 + 4 * k2 * 0.0434 * GRAVITY_MPS2 / 4)) / (2 * k2)
    assert v.hover_rotor_speed_rad_s == pytest.approx(rpm_hover * math.pi / 30.0, rel=0.01)
    a_up, b_up, a_dn, b_dn = (13.996001897562685, 0.00011093207920685363, 5.933168530682111,
                              0.00031951312393561264)  # rotor_dyn_coef
    taus = (1 / (a_up + 2 * b_up * rpm_hover), 1 / (a_dn + 2 * b_dn * rpm_hover))
    assert v.motor_time_constant_s == pytest.approx(sum(taus) / 2)
    assert 0.055 < v.motor_time_constant_s < 0.065  # issue 24's "near 0.06 s at hover"
    t1, t2 = 1.65886356219615e-9, 2.4693477924534137e-12  # rpm2torque
    ratio = (t1 * rpm_hover + t2 * rpm_hover**2) / (k1 * rpm_hover + k2 * rpm_hover**2)
    assert v.torque_coefficient_nm_s2 == pytest.approx(ratio * v.thrust_coefficient_n_s2)
    assert v.linear_drag_coefficient_kg_s == 0.021643637770852733  # drag_matrix xx, yy
    assert v.drag_coefficient_kg_m == 0.0 and v.aero_moment_coefficient_nm_s2 == (0, 0, 0)
    assert v.command_rate_hz == 50.0 and v.attitude_rate_hz == 500.0
    sources = PRESET_SOURCES["cf21B_500"]
    assert all("crazyflow 0.4.0" in sources[k] for k in (
        "mass_kg", "inertia_kg_m2", "arm_length_m", "thrust_coefficient_n_s2",
        "torque_coefficient_nm_s2", "motor_time_constant_s", "linear_drag_coefficient_kg_s"))
    assert "lsy_drone_racing commit eb891d0" in sources["command_rate_hz"]


def test_cf2x_and_crazyflie_are_one_preset() -> None:
    """``crazyflie`` is an alias of ``cf2x``: the same object (its name stays "crazyflie", so
    flight records and the tuned inner-loop gains are unchanged), the same sources; both
    names are accepted wherever a preset is."""
    from trackdesigner.core.vehicle.inner import default_gains
    from trackdesigner.server.api.schemas import VEHICLES

    assert get_vehicle("cf2x") is get_vehicle("crazyflie")
    assert get_vehicle("cf2x").name == "crazyflie"
    assert PRESET_SOURCES["cf2x"] is PRESET_SOURCES["crazyflie"]
    assert load_vehicle("cf2x") is get_vehicle("crazyflie")
    assert default_gains(get_vehicle("cf2x")) == default_gains(get_vehicle("crazyflie"))
    assert {"cf2x", "crazyflie", "cf21B_500"} <= set(VEHICLES)
    # the classic Crazyflie declares no interface rates (its vehicle files stay as they were)
    assert get_vehicle("cf2x").command_rate_hz == get_vehicle("cf2x").attitude_rate_hz == 0.0


def test_interface_rates_are_optional_and_round_trip(tmp_path) -> None:
    """command_rate_hz / attitude_rate_hz: optional (0, not declared), written by
    vehicle_to_dict, read back from a file; negative or non-numeric refused by name."""
    doc = vehicle_to_dict(get_vehicle("cf21B_500"))
    assert doc["command_rate_hz"] == 50.0 and doc["attitude_rate_hz"] == 500.0
    path = tmp_path / "cfb.json"
    path.write_text(json.dumps(doc))
    assert load_vehicle(path) == get_vehicle("cf21B_500")
    old = {k: x for k, x in doc.items() if k not in ("command_rate_hz", "attitude_rate_hz")}
    v = vehicle_from_dict(old)
    assert v.command_rate_hz == 0.0 and v.attitude_rate_hz == 0.0
    assert v == replace(get_vehicle("cf21B_500"), command_rate_hz=0.0, attitude_rate_hz=0.0)
    for key, bad in (("command_rate_hz", -50.0), ("attitude_rate_hz", "fast"),
                     ("command_rate_hz", math.inf)):
        with pytest.raises(InvalidVehicleError, match=key):
            vehicle_from_dict(doc | {key: bad})
