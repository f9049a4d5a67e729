"""Wind (mean + Gauss-Markov gusts), state noise, and the --wind / --noise option forms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.sim.disturbances import (
    NoiseConfig,
    StateNoise,
    Wind,
    WindConfig,
    parse_noise,
    parse_wind,
)

GUSTY = WindConfig((2.0, -1.0, 0.5), gust_std_mps=1.5, gust_time_constant_s=2.0)


def test_same_seed_gives_the_same_wind_and_another_seed_does_not() -> None:
    a = Wind(GUSTY, np.random.default_rng(7)).sample(500, 0.01)
    b = Wind(GUSTY, np.random.default_rng(7)).sample(500, 0.01)
    c = Wind(GUSTY, np.random.default_rng(8)).sample(500, 0.01)
    assert a.shape == (500, 3) and np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_splitting_a_run_into_calls_continues_the_process() -> None:
    whole = Wind(GUSTY, np.random.default_rng(3)).sample(100, 0.02)
    wind = Wind(GUSTY, np.random.default_rng(3))
    parts = np.vstack([wind.sample(n, 0.02) for n in (1, 20, 0, 37, 42)])
    assert np.allclose(parts, whole, rtol=0.0, atol=1e-12)


def test_without_gusts_the_mean_is_exact_and_no_randomness_is_used() -> None:
    rng = np.random.default_rng(1)
    before = rng.bit_generator.state
    wind = Wind(WindConfig((3.0, 0.0, -0.25)), rng)
    out = wind.sample(50, 0.001)
    assert out.shape == (50, 3) and np.all(out == [3.0, 0.0, -0.25])
    assert rng.bit_generator.state == before
    assert wind.sample(0, 0.001).shape == (0, 3)


@pytest.mark.parametrize("dt_s", [0.05, 1.0])
def test_long_gust_sample_has_the_configured_mean_and_std(dt_s: float) -> None:
    n = 200_000  # 5000 or 100000 time constants: the estimates' std is < 2 % of gust_std
    out = Wind(GUSTY, np.random.default_rng(11)).sample(n, dt_s)
    assert np.allclose(out.mean(axis=0), GUSTY.mean_mps, atol=0.15)
    assert np.allclose(out.std(axis=0), 1.5, rtol=0.06)


def test_gust_autocorrelation_at_one_time_constant_is_exp_minus_one() -> None:
    dt_s, tau = 0.05, GUSTY.gust_time_constant_s
    lag = round(tau / dt_s)
    g = Wind(GUSTY, np.random.default_rng(5)).sample(200_000, dt_s) - GUSTY.mean_mps
    g = g - g.mean(axis=0)
    rho = (g[:-lag] * g[lag:]).mean(axis=0) / g.var(axis=0)
    assert np.allclose(rho, math.exp(-1.0), atol=0.05)
    rho_1 = (g[:-1] * g[1:]).mean(axis=0) / g.var(axis=0)
    assert np.allclose(rho_1, math.exp(-dt_s / tau), atol=0.01)


def test_wind_refuses_bad_configs_and_arguments() -> None:
    with pytest.raises(InvalidOptionError, match="mean"):
        WindConfig((1.0, 2.0))  # type: ignore[arg-type]
    with pytest.raises(InvalidOptionError, match="gust_time_constant_s"):
        WindConfig(gust_time_constant_s=0.0)
    with pytest.raises(InvalidOptionError, match="gust_std_mps"):
        WindConfig(gust_std_mps=-1.0)
    with pytest.raises(InvalidOptionError, match="mean speed"):
        WindConfig((40.0, 40.0, 0.0))
    wind = Wind(GUSTY, np.random.default_rng(0))
    with pytest.raises(InvalidOptionError, match="n must"):
        wind.sample(-1, 0.01)
    with pytest.raises(InvalidOptionError, match="dt_s"):
        wind.sample(3, float("nan"))


def test_state_noise_has_the_configured_std_and_leaves_the_inputs_alone() -> None:
    noise = StateNoise(NoiseConfig(0.02, 0.05, 0.01), np.random.default_rng(2))
    pos, vel = np.zeros((50_000, 3)), np.ones((50_000, 3))
    yaw = np.full(50_000, 0.5)
    p, v, y = noise.apply(pos, vel, yaw)
    assert np.all(pos == 0.0) and np.all(vel == 1.0) and np.all(yaw == 0.5)
    assert np.allclose(p.std(axis=0), 0.02, rtol=0.03) and np.allclose(p.mean(), 0.0, atol=1e-3)
    assert np.allclose(v.std(axis=0), 0.05, rtol=0.03) and abs(v.mean() - 1.0) < 1e-3
    assert y.std() == pytest.approx(0.01, rel=0.03)
    p1, _, y1 = noise.apply(np.zeros(3), np.zeros(3), 0.5)
    p2, _, _ = noise.apply(np.zeros(3), np.zeros(3), 0.5)
    assert isinstance(y1, float) and not np.array_equal(p1, p2)  # a fresh draw per call


def test_zero_noise_returns_exact_copies_without_drawing() -> None:
    rng = np.random.default_rng(4)
    before = rng.bit_generator.state
    pos = np.array([1.0, 2.0, 3.0])
    p, v, y = StateNoise(NoiseConfig(), rng).apply(pos, [0.5, 0.0, 0.0], 1.25)
    assert np.array_equal(p, pos) and p is not pos and np.array_equal(v, [0.5, 0.0, 0.0])
    assert y == 1.25 and rng.bit_generator.state == before


def test_parse_wind_accepts_the_documented_forms() -> None:
    w = parse_wind("3,0,0")
    assert w == WindConfig((3.0, 0.0, 0.0)) and w.gust_std_mps == 0.0
    w = parse_wind(" 2, 1 ,0, 1.5, 3 ")
    assert w.mean_mps == (2.0, 1.0, 0.0) and w.gust_std_mps == 1.5
    assert w.gust_time_constant_s == 3.0
    assert parse_wind("0,0,-1,0.5").gust_time_constant_s == 2.0


@pytest.mark.parametrize("text,why", [
    ("", "3 or 4 or 5 numbers"), ("3,0", "got 2"), ("1,2,3,4,5,6", "got 6"),
    ("a,0,0", "value 1"), ("1,,0", "value 2"), ("nan,0,0", "finite"), ("0,inf,0", "finite"),
    ("40,40,0", "mean speed"), ("1,0,0,-1", "gust_std"), ("1,0,0,60", "gust_std"),
    ("1,0,0,1,0", "tau"), ("1,0,0,1,-2", "tau"), ("1,0,0,1,1e9", "tau"),
])
def test_parse_wind_refuses_bad_text(text: str, why: str) -> None:
    with pytest.raises(InvalidOptionError, match="--wind") as info:
        parse_wind(text)
    assert why in str(info.value)


def test_parse_noise_accepts_the_documented_forms() -> None:
    assert parse_noise("0.02,0.05,0.01") == NoiseConfig(0.02, 0.05, 0.01)
    assert parse_noise("0.1") == NoiseConfig(position_std_m=0.1)
    assert parse_noise("0, 0.3") == NoiseConfig(velocity_std_mps=0.3)


@pytest.mark.parametrize("text,why", [
    ("", "value 1"), ("x", "not a number"), ("0.1,0.1,0.1,0.1", "got 4"), ("-0.1", "pos_std"),
    ("0.1,-1", "vel_std"), ("0,0,4", "yaw_std"), ("100", "pos_std"), ("0.1,nan", "finite"),
    ("0.1,,0.1", "value 2"),
])
def test_parse_noise_refuses_bad_text(text: str, why: str) -> None:
    with pytest.raises(InvalidOptionError, match="--noise") as info:
        parse_noise(text)
    assert why in str(info.value)


def test_parse_refuses_non_text_and_overlong_text() -> None:
    with pytest.raises(InvalidOptionError, match="--wind"):
        parse_wind(3.0)  # type: ignore[arg-type]
    with pytest.raises(InvalidOptionError, match="too long"):
        parse_noise("0" * 1000)
