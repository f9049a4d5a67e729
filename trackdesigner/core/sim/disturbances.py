"""Disturbances for the simulator: wind with Gauss-Markov gusts, and state-estimate noise.

World frame z-up, SI units. Randomness comes only from the ``numpy.random.Generator`` passed
in; with zero standard deviations nothing is drawn and the output is exact.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trackdesigner.core.errors import InvalidOptionError
from trackdesigner.core.geometry.types import FloatArray

MAX_WIND_MPS = 50.0
MAX_GUST_TIME_CONSTANT_S = 3600.0
MAX_POSITION_STD_M = 10.0
MAX_VELOCITY_STD_MPS = 10.0
MAX_YAW_STD_RAD = math.pi
MAX_OPTION_CHARS = 200
MAX_SAMPLES = 100_000_000


def _number(what: str, value: object) -> float:
    """``value`` as a finite float, else InvalidOptionError naming ``what``."""
    if isinstance(value, bool | np.complexfloating) \
            or not isinstance(value, int | float | np.number):
        raise InvalidOptionError(f"{what} must be a number, got {type(value).__name__}")
    try:
        v = float(value)
    except OverflowError:
        raise InvalidOptionError(f"{what} is too large") from None
    if not math.isfinite(v):
        raise InvalidOptionError(f"{what} must be finite, got {v}")
    return v


def bounded_number(what: str, value: object, limit: float, unit: str = "") -> float:
    """``value`` as a float in [0, limit], else InvalidOptionError naming ``what`` (and
    ``unit`` after the bounds, when given)."""
    v = _number(what, value)
    u = f" {unit}" if unit else ""
    if v < 0.0:
        raise InvalidOptionError(f"{what} must be >= 0{u}, got {v:g}")
    if v > limit:
        raise InvalidOptionError(f"{what} must be at most {limit:g}{u}, got {v:g}")
    return v


@dataclass(frozen=True)
class WindConfig:
    """Wind: ``mean_mps`` (3, world frame) plus gusts of stationary std ``gust_std_mps`` per
    axis, a first-order Gauss-Markov process with time constant ``gust_time_constant_s``."""

    mean_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_mps: float = 0.0
    gust_time_constant_s: float = 2.0

    def __post_init__(self) -> None:
        mean = self.mean_mps
        if isinstance(mean, str | bytes) or not hasattr(mean, "__len__") or len(mean) != 3:
            raise InvalidOptionError("wind mean_mps must be 3 numbers (vx, vy, vz)")
        m = tuple(_number(f"wind mean_mps[{i}]", x) for i, x in enumerate(mean))
        speed = math.hypot(*m)
        if speed > MAX_WIND_MPS:
            raise InvalidOptionError(f"wind mean speed {speed:g} m/s exceeds {MAX_WIND_MPS:g}")
        object.__setattr__(self, "mean_mps", m)
        object.__setattr__(self, "gust_std_mps",
                           bounded_number("wind gust_std_mps", self.gust_std_mps, MAX_WIND_MPS))
        tau = _number("wind gust_time_constant_s", self.gust_time_constant_s)
        if not 0.0 < tau <= MAX_GUST_TIME_CONSTANT_S:
            raise InvalidOptionError(f"wind gust_time_constant_s must be in (0, "
                                     f"{MAX_GUST_TIME_CONSTANT_S:g}], got {tau:g}")
        object.__setattr__(self, "gust_time_constant_s", tau)


class Wind:
    """Wind velocity per physics step (world frame, m/s), gust state carried between calls.

    The gust state starts from its stationary distribution N(0, std^2) (drawn here when the
    std is positive), so the statistics hold from the first sample.
    """

    def __init__(self, config: WindConfig, rng: np.random.Generator) -> None:
        self._config = config
        self._rng = rng
        self._mean = np.array(config.mean_mps, dtype=float)
        self._std = config.gust_std_mps
        self._gust = (rng.normal(0.0, self._std, 3) if self._std > 0.0 else np.zeros(3))
        self._still = np.zeros((0, 3))

    @property
    def config(self) -> WindConfig:
        return self._config

    @property
    def gust_mps(self) -> FloatArray:
        """Current gust (wind minus mean), shape (3,), m/s: the next sample's value."""
        return self._gust.copy()

    def sample(self, n: int, dt_s: float) -> FloatArray:
        """Wind for the next ``n`` steps of ``dt_s`` seconds, shape (n, 3), m/s.

        Row i is the wind during step i (without gusts the same array every call: read it,
        do not write to it); the gust follows the exact discretisation
        ``g[k+1] = a g[k] + sqrt(1 - a^2) std e[k]``, ``a = exp(-dt/tau)``. Splitting a run
        into several calls gives the same values as one call.
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or not 0 <= n <= MAX_SAMPLES:
            raise InvalidOptionError(f"n must be an integer in [0, {MAX_SAMPLES}], got {n!r}")
        dt = _number("dt_s", dt_s)
        if dt < 0.0:
            raise InvalidOptionError(f"dt_s must be >= 0, got {dt:g}")
        return self.next_steps(int(n), dt)

    def next_steps(self, n: int, dt: float) -> FloatArray:
        """:meth:`sample` without its checks (the simulator's, whose step is checked once)."""
        if self._std == 0.0 or n == 0:
            if self._still.shape[0] != n:  # the same rows every call: made once
                self._still = np.tile(self._mean, (n, 1))
            return self._still
        a = math.exp(-dt / self._config.gust_time_constant_s)
        b = math.sqrt(max(0.0, 1.0 - a * a)) * self._std
        e = self._rng.standard_normal((n, 3))
        # y[k] = a y[k-1] + b e[k], y[-1] = current gust; rows: current gust, then y[0..n-2]
        from scipy.signal import lfilter  # here: scipy.signal takes ~1 s to import

        y, _ = lfilter([b], [1.0, -a], e, axis=0, zi=(a * self._gust)[None, :])
        out = np.empty((n, 3))
        out[0] = self._gust
        out[1:] = y[:-1]
        self._gust = y[-1].copy()
        return out + self._mean


@dataclass(frozen=True)
class NoiseConfig:
    """White Gaussian noise on the state estimate: std per axis of position (m), velocity
    (m/s) and yaw (rad)."""

    position_std_m: float = 0.0
    velocity_std_mps: float = 0.0
    yaw_std_rad: float = 0.0

    def __post_init__(self) -> None:
        for name, limit in (("position_std_m", MAX_POSITION_STD_M),
                            ("velocity_std_mps", MAX_VELOCITY_STD_MPS),
                            ("yaw_std_rad", MAX_YAW_STD_RAD)):
            value = bounded_number(f"noise {name}", getattr(self, name), limit)
            object.__setattr__(self, name, value)


class StateNoise:
    """Adds independent white noise to each measured state (a fresh draw per call)."""

    def __init__(self, config: NoiseConfig, rng: np.random.Generator) -> None:
        self._config = config
        self._rng = rng

    @property
    def config(self) -> NoiseConfig:
        return self._config

    def apply(self, position: FloatArray, velocity: FloatArray,
              yaw: float | FloatArray) -> tuple[FloatArray, FloatArray, float | FloatArray]:
        """Noisy copies of ``position`` (m), ``velocity`` (m/s), ``yaw`` (rad, not wrapped).

        Any shapes (e.g. (3,) or (n, 3)); a scalar yaw comes back as a float. A zero std
        draws nothing for that quantity.
        """
        c = self._config
        out = []
        for value, std in ((position, c.position_std_m), (velocity, c.velocity_std_mps),
                           (yaw, c.yaw_std_rad)):
            v = np.array(value, dtype=float)
            if std > 0.0:
                v = v + self._rng.normal(0.0, std, v.shape)
            out.append(v)
        p, v, y = out
        return p, v, (float(y) if y.ndim == 0 else y)


def _fields(option: str, text: object, counts: Sequence[int], form: str) -> list[float]:
    """Comma-separated numbers of a CLI option, checked for type, count and finiteness."""
    if not isinstance(text, str):
        raise InvalidOptionError(f"{option} must be text of the form {form!r}")
    if len(text) > MAX_OPTION_CHARS:
        raise InvalidOptionError(f"{option} is too long ({len(text)} characters)")
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in counts:
        raise InvalidOptionError(f"{option} {text!r}: expected {form!r} "
                                 f"({' or '.join(map(str, counts))} numbers), got {len(parts)}")
    values = []
    for i, part in enumerate(parts, start=1):
        try:
            v = float(part)
        except ValueError:
            raise InvalidOptionError(f"{option} {text!r}: value {i} ({part!r}) is not a number")\
                from None
        if not math.isfinite(v):
            raise InvalidOptionError(f"{option} {text!r}: value {i} must be finite, got {part}")
        values.append(v)
    return values


def parse_wind(text: str) -> WindConfig:
    """``--wind "vx,vy,vz[,gust_std[,tau]]"`` (m/s, m/s, s), e.g. "3,0,0" or "2,1,0,1.5,3"."""
    option, form = "--wind", "vx,vy,vz[,gust_std[,tau]]"
    v = _fields(option, text, (3, 4, 5), form)
    speed = math.hypot(*v[:3])
    if speed > MAX_WIND_MPS:
        raise InvalidOptionError(f"{option} {text!r}: mean speed {speed:g} m/s exceeds the "
                                 f"limit {MAX_WIND_MPS:g} m/s")
    if len(v) > 3 and not 0.0 <= v[3] <= MAX_WIND_MPS:
        raise InvalidOptionError(f"{option} {text!r}: gust_std must be in [0, "
                                 f"{MAX_WIND_MPS:g}] m/s, got {v[3]:g}")
    if len(v) > 4 and not 0.0 < v[4] <= MAX_GUST_TIME_CONSTANT_S:
        raise InvalidOptionError(f"{option} {text!r}: tau must be in (0, "
                                 f"{MAX_GUST_TIME_CONSTANT_S:g}] s, got {v[4]:g}")
    kwargs = {}
    if len(v) > 3:
        kwargs["gust_std_mps"] = v[3]
    if len(v) > 4:
        kwargs["gust_time_constant_s"] = v[4]
    return WindConfig((v[0], v[1], v[2]), **kwargs)


def parse_noise(text: str) -> NoiseConfig:
    """``--noise "pos_std[,vel_std[,yaw_std]]"`` (m, m/s, rad), e.g. "0.02,0.05,0.01"."""
    option, form = "--noise", "pos_std[,vel_std[,yaw_std]]"
    v = _fields(option, text, (1, 2, 3), form)
    names = ("pos_std", "vel_std", "yaw_std")
    limits = (MAX_POSITION_STD_M, MAX_VELOCITY_STD_MPS, MAX_YAW_STD_RAD)
    for name, value, limit in zip(names, v, limits, strict=False):
        if not 0.0 <= value <= limit:
            raise InvalidOptionError(f"{option} {text!r}: {name} must be in [0, {limit:g}], "
                                     f"got {value:g}")
    return NoiseConfig(*v)
