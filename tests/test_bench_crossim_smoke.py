"""``benchmarks/bench_crossim.py``'s half that needs no crazyflow: the step figures and our
simulator's hover-to-hover step on the cf21B_500. (crazyflow's half runs only where crazyflow
is installed, ``pip install -e .[crazyflow]``; it is not tested here.)"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from trackdesigner.core.vehicle.params import get_vehicle

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_crossim.py"


@pytest.fixture(scope="module")
def bench() -> ModuleType:
    spec = importlib.util.spec_from_file_location("bench_crossim", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_crossim"] = mod
    spec.loader.exec_module(mod)
    return mod


def test_step_metrics_of_known_responses(bench: ModuleType) -> None:
    """A first-order lag: rise tau ln 9, no overshoot, into 5 % after tau ln 20; a second-order
    system: the overshoot exp(-zeta pi / sqrt(1 - zeta^2)); a step down works the same."""
    t = np.linspace(0.0, 3.0, 30001)
    tau = 0.2
    m = bench.step_metrics(t, 2.0 - np.exp(-t / tau), 1.0, 2.0)
    assert m.rise_s == pytest.approx(tau * math.log(9.0), rel=1e-4)
    assert m.overshoot_pct == 0.0
    assert m.settling_s == pytest.approx(tau * math.log(20.0), abs=2e-4)
    zeta, wn = 0.3, 10.0
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2)
                                      * np.sin(wd * t))
    m2 = bench.step_metrics(t, -y, 0.0, -1.0)
    assert m2.overshoot_pct == pytest.approx(
        100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-3)
    assert m2.settling_s is not None and m2.settling_s > m2.rise_s
    never = bench.step_metrics(t, 0.5 * (1 - np.exp(-t / tau)), 0.0, 1.0)
    assert never.rise_s is None and never.settling_s is None
    assert never.final_error_m == pytest.approx(0.5, abs=1e-6)
    with pytest.raises(ValueError, match="non-zero"):
        bench.step_metrics(t, y, 1.0, 1.0)


def test_our_step_hovers_then_steps(bench: ModuleType) -> None:
    """The cf21B_500 hovers at 1 m, then follows a raw 1 m setpoint step up (z) and along x
    to rest at the target, the records starting at the command on the physics grid."""
    v = get_vehicle("cf21B_500")
    t, p = bench.our_step(v, axis=2, after_s=4.0)
    assert t[0] == 0.0 and np.all(np.diff(t) > 0) and t[-1] == pytest.approx(4.0)
    np.testing.assert_allclose(p[0], bench.HOVER_M, atol=1e-6)  # settled hover before
    z = bench.step_case(t, p, 2)
    assert z["settling_s"] is not None and abs(z["final_error_m"]) < 0.01
    assert 0.0 < z["rise_s"] < 2.0 and z["cross_axis_peak_m"] < 0.01
    t, p = bench.our_step(v, axis=0, after_s=4.0, disturbance_observer=False)
    x = bench.step_case(t, p, 0)
    assert x["settling_s"] is not None and abs(x["final_error_m"]) < 0.02
    assert p[:, 2].min() > 0.8  # the altitude holds while it tilts
    # with the disturbance observer (our default; it models the 0.13 s tilt lag) it settles
    t, p = bench.our_step(v, axis=0, after_s=4.0)
    x = bench.step_case(t, p, 0)
    assert x["settling_s"] is not None and x["settling_s"] < 2.0
    assert abs(x["final_error_m"]) < 0.02


def test_our_attitude_step(bench: ModuleType) -> None:
    """Roll 10 deg on the cf21B_500's inner loops: crazyflow's Mellinger loop rises in about
    0.27 s without overshoot (measured with --attitude)."""
    v = get_vehicle("cf21B_500")
    ang = math.radians(10.0)
    t, rpy = bench.our_attitude_step(v, 0, ang, duration_s=0.6)
    r = bench.attitude_case(t, rpy, 0, ang)
    assert r["rise_s"] == pytest.approx(0.27, abs=0.01) and r["overshoot_pct"] < 0.5
    assert np.abs(rpy[:, 1:]).max() < math.radians(0.5)


def test_main_without_crazyflow_prints_our_half(bench: ModuleType, monkeypatch, capsys) -> None:
    monkeypatch.setattr(bench, "_crazyflow_available", lambda: False)
    assert bench.main(["--axis", "z", "--json"]) == 1
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["crazyflow"] is None and set(out["steps"]) == {"z"}
    assert {"ours", "ours_no_observer"} == set(out["steps"]["z"])
    assert "crazyflow is not installed" in captured.err


def test_step_differences_pair_the_cases(bench: ModuleType) -> None:
    """Each comparison present in a case gives (ours - theirs) / |theirs| in %; a missing
    case is left out, a missing figure is None."""
    case = {"ours": {"rise_s": 0.5, "overshoot_pct": 6.0},
            "crazyflow": {"rise_s": 0.4, "overshoot_pct": 4.0},
            "ours_no_observer": {"rise_s": None, "overshoot_pct": 1.0}}
    d = bench.step_differences(case)
    own = "ours against crazyflow's own state controller"
    assert d[own]["rise_s"] == pytest.approx(25.0) and d[own]["overshoot_pct"] == 50.0
    no_dob = d["ours (no DOB) against crazyflow's own state controller"]
    assert no_dob["rise_s"] is None and no_dob["overshoot_pct"] == pytest.approx(-75.0)
    assert "the same LQR on both plants" not in d


def test_the_corpus_flights_use_simulates_own_spec(bench: ModuleType) -> None:
    """The flights' "ours" is what ``simulate --race --vehicle cf21B_500`` flies: the MPC at
    RACE_MPC for the race line, the LQR within limits; the corpus is every Crazyflie
    course, and the thrust gain is crazyflow's (132000 x 0.8 / 65535 x 0.0393 / 0.0434)."""
    from trackdesigner.core.control.mpc import RACE_MPC

    paths = bench.corpus_paths()
    assert len(paths) == 3 and all(Path(p).is_file() for p in paths)
    race = bench.simulate_spec(paths[0], "race")
    assert (race.controller, race.timing_mode, race.vehicle) == ("mpc", "race", "cf21B_500")
    assert (race.mpc_horizon, race.mpc_rate_hz) == (RACE_MPC.horizon, RACE_MPC.rate_hz)
    assert bench.simulate_spec(paths[0], "limits").controller == "lqr"
    assert bench.STATE_THRUST_GAIN == pytest.approx(1.459, abs=1e-3)


def test_the_tilt_of_recorded_attitudes(bench: ModuleType) -> None:
    """Level is 0 deg; a roll of 30 deg about x is 30 deg (wxyz quaternions)."""
    half = math.radians(30.0) / 2.0
    q = np.array([[1.0, 0.0, 0.0, 0.0], [math.cos(half), math.sin(half), 0.0, 0.0]])
    assert bench._max_tilt_deg(np.arange(2.0), q) == pytest.approx(30.0)
    assert bench._max_tilt_deg(np.arange(1.0), q[:1]) == pytest.approx(0.0)
