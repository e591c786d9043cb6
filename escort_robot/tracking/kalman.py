"""Constant-velocity Kalman filter on the escortee's floor position, in the world frame.

State x = [px, py, vx, vy]ᵀ (column, shape (4, 1)) in the odometry frame, so the
robot's own motion is never mistaken for the escortee's: measurements are moved into
the world frame with the base pose at capture time before they reach this filter.

Process model (continuous white-noise acceleration of spectral density q = σa² · 1 s,
so σa is the velocity std gained per second of coasting; exact for any dt, so many
short steps give the same covariance as one long one):

    F(dt) = [[I, dt I], [0, I]]
    Q(dt) = q [[dt³/3 I, dt²/2 I], [dt²/2 I, dt I]]

Measurement z = H x + noise, H = [I 0] (shape (2, 4)), R given per measurement.

Gating uses the innovation's squared Mahalanobis distance computed *before* update:

    y = z - H x⁻,   S = H P⁻ Hᵀ + R,   d² = yᵀ S⁻¹ y,   accept if d² <= χ²₂(p_gate)

A track whose position 1-sigma (largest eigen-axis) exceeds ``max_position_sigma_m``
is lost: the next measurement re-initialises it instead of being gated against a
stale state.

Cost. The filterpy filter is the estimator: every frame's predict and update run on
it. The control loop asks for the state at *now* every tick (100 Hz) without stepping
the filter; for that it needs only the position, the velocity and the position block
of P at now, which the block form of F P Fᵀ + Q gives in closed form from the
posterior's 4 + 16 numbers (P = [[A, B], [Bᵀ, C]] in 2 x 2 blocks):

    p' = p + dt v,   v' = v,   A' = A + dt (B + Bᵀ) + dt² C + q dt³/3 I

(:func:`predict_position`, equal to filterpy's predict to rounding; tests/tracking).
Numpy costs about a microsecond an operation on these tiny arrays, so this runs on
Python floats, as do the gate (a 2 x 2 inverse) and the worst-axis sigma (the larger
eigenvalue of a symmetric 2 x 2). F(dt) and Q(dt) for the filter's own predict are
cached per dt: frames arrive at a few distinct intervals.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import NDArray
from scipy.stats import chi2

from escort_robot.config import TrackingConfig

INITIAL_SPEED_SIGMA_MPS = 1.5  # a fresh track may be walking at up to ~1.5 m/s either way

Array = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class MeasureResult:
    accepted: bool
    mahalanobis_sq: float  # 0.0 when the track was (re-)initialised
    initialised: bool  # a new track started from this measurement


class PositionPrediction(NamedTuple):
    """The track at one instant: position, velocity, and the position block of P."""

    x_m: float
    y_m: float
    vx_mps: float
    vy_mps: float
    var_x_m2: float  # P[0, 0]
    cov_xy_m2: float  # P[1, 0] (= P[0, 1])
    var_y_m2: float  # P[1, 1]

    @property
    def sigma_m(self) -> float:
        """1-sigma along the worst position axis."""
        return _worst_axis_sigma(self.var_x_m2, self.cov_xy_m2, self.var_y_m2)


# A posterior as Python floats: [px, py, vx, vy] and the rows of P (4 x 4).
Moments = tuple[list[float], list[list[float]]]


def transition(dt_s: float) -> Array:
    """F(dt), shape (4, 4)."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt_s
    return f


def process_noise(dt_s: float, accel_noise_mps2: float) -> Array:
    """Q(dt) of the continuous white-acceleration model, shape (4, 4)."""
    q = accel_noise_mps2 * accel_noise_mps2
    m = np.zeros((4, 4))
    m[0, 0] = m[1, 1] = q * (dt_s**3 / 3.0)
    m[0, 2] = m[2, 0] = m[1, 3] = m[3, 1] = q * (dt_s**2 / 2.0)
    m[2, 2] = m[3, 3] = q * dt_s
    return m


@functools.lru_cache(maxsize=256)
def _transition_and_noise(dt_s: float, accel_noise_mps2: float) -> tuple[Array, Array]:
    """(F(dt), Q(dt)), read-only: shared by every predict with this dt (module docstring)."""
    f, q = transition(dt_s), process_noise(dt_s, accel_noise_mps2)
    f.setflags(write=False)
    q.setflags(write=False)
    return f, q


class PositionFilter:
    """filterpy KalmanFilter with variable dt, coasting, gating and loss detection."""

    def __init__(
        self,
        accel_noise_mps2: float,
        gate_probability: float,
        max_position_sigma_m: float,
        initial_speed_sigma_mps: float = INITIAL_SPEED_SIGMA_MPS,
    ) -> None:
        if not accel_noise_mps2 > 0.0:
            raise ValueError(f"accel_noise_mps2 must be > 0, got {accel_noise_mps2}")
        if not 0.0 < gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0, 1), got {gate_probability}")
        if not max_position_sigma_m > 0.0:
            raise ValueError(f"max_position_sigma_m must be > 0, got {max_position_sigma_m}")
        self.accel_noise_mps2 = accel_noise_mps2
        self.gate_threshold = float(chi2.ppf(gate_probability, df=2))
        self.max_position_sigma_m = max_position_sigma_m
        self.initial_speed_sigma_mps = initial_speed_sigma_mps
        self._kf = _new_filter()
        self._t_s = 0.0
        self._initialised = False
        self._moments: Moments | None = None  # the filter's x and P as floats, once read

    @classmethod
    def from_config(cls, tracking: TrackingConfig) -> PositionFilter:
        return cls(
            tracking.accel_noise_mps2, tracking.gate_probability, tracking.max_position_sigma_m
        )

    # ------------------------------------------------------------------ state access

    @property
    def initialised(self) -> bool:
        return self._initialised

    @property
    def time_s(self) -> float:
        """The time the state refers to."""
        return self._t_s

    @property
    def state(self) -> Array:
        """[px, py, vx, vy], shape (4,), a copy."""
        return np.asarray(self._kf.x, dtype=float).reshape(4).copy()

    @property
    def covariance(self) -> Array:
        """P, shape (4, 4), a copy."""
        return np.asarray(self._kf.P, dtype=float).copy()

    @property
    def position_m(self) -> tuple[float, float]:
        x = self.state
        return float(x[0]), float(x[1])

    @property
    def velocity_mps(self) -> tuple[float, float]:
        x = self.state
        return float(x[2]), float(x[3])

    @property
    def position_covariance(self) -> Array:
        """Position block of P, shape (2, 2)."""
        return self.covariance[:2, :2]

    @property
    def moments(self) -> Moments:
        """The filter's x and P as Python floats (shared: do not modify them)."""
        if self._moments is None:  # read once after each filter step
            self._moments = (self._kf.x.ravel().tolist(), self._kf.P.tolist())
        return self._moments

    @property
    def position_sigma_m(self) -> float:
        p = self.moments[1]
        return _worst_axis_sigma(p[0][0], p[1][0], p[1][1])

    @property
    def alive(self) -> bool:
        """Initialised and not yet coasted past the loss threshold."""
        return self._initialised and self.position_sigma_m <= self.max_position_sigma_m

    def predicted(self, t_s: float) -> tuple[Array, Array]:
        """(x (4,), P (4, 4)) predicted to ``t_s`` without touching the filter."""
        return predict(self.state, self.covariance, t_s - self._t_s, self.accel_noise_mps2)

    def predicted_position(self, t_s: float) -> PositionPrediction:
        """What :meth:`predicted` says of position and velocity at ``t_s``, in closed
        form on floats (module docstring): the control loop's per-tick query."""
        moments = self._moments  # self.moments without the property call: every tick
        if moments is None:
            moments = self.moments
        return predict_position(moments, t_s - self._t_s, self.accel_noise_mps2)

    # ------------------------------------------------------------------ filter steps

    def initialise(self, z_world: Array, r: Array, t_s: float) -> None:
        """Start a track at ``z_world`` (2,) with measurement covariance ``r`` (2, 2)."""
        z = _column(z_world)
        self._kf.x = np.vstack([z, np.zeros((2, 1))])  # (4, 1): filterpy wants columns
        p = np.zeros((4, 4))
        p[:2, :2] = _check_cov(r)
        p[2:, 2:] = np.eye(2) * self.initial_speed_sigma_mps**2
        self._kf.P = p
        self._t_s = float(t_s)
        self._initialised = True
        self._moments = None

    def predict_to(self, t_s: float) -> None:
        """Advance the state to ``t_s``; an older time (out-of-order input) is a no-op."""
        if not self._initialised:
            raise RuntimeError("PositionFilter.predict_to before initialise")
        dt = t_s - self._t_s
        if dt <= 0.0:
            return
        f, q = _transition_and_noise(dt, self.accel_noise_mps2)
        self._kf.predict(F=f, Q=q)
        self._t_s = float(t_s)
        self._moments = None

    def gate(self, z_world: Array, r: Array) -> tuple[float, bool]:
        """(d², accepted) of a measurement against the current prior; no state change."""
        if not self._initialised:
            raise RuntimeError("PositionFilter.gate before initialise")
        return self._gate(_column(z_world), _check_cov(r))

    def _gate(self, z: Array, r: Array) -> tuple[float, bool]:
        """:meth:`gate` of a checked z (2, 1) and R (2, 2), on floats: with y = z - H x
        and S = P_pos + R, d² = yᵀ S⁻¹ y = (s11 y0² - (s01 + s10) y0 y1 + s00 y1²) / det S."""
        x, p = self.moments
        (z0,), (z1,) = z.tolist()
        (r00, r01), (r10, r11) = r.tolist()
        y0, y1 = z0 - x[0], z1 - x[1]
        s00, s01, s10, s11 = p[0][0] + r00, p[0][1] + r01, p[1][0] + r10, p[1][1] + r11
        det = s00 * s11 - s01 * s10
        d2 = (
            (s11 * y0 * y0 - (s01 + s10) * y0 * y1 + s00 * y1 * y1) / det if det > 0.0 else math.inf
        )
        if not math.isfinite(d2):
            return math.inf, False
        return d2, d2 <= self.gate_threshold

    def update(self, z_world: Array, r: Array) -> None:
        if not self._initialised:
            raise RuntimeError("PositionFilter.update before initialise")
        self._kf.update(_column(z_world), R=_check_cov(r))
        self._moments = None

    def miss(self) -> None:
        """A frame without a usable measurement: the posterior is the prior."""
        if self._initialised:
            self._kf.update(None)  # x and P unchanged: the moments still hold

    def measure(self, t_s: float, z_world: Array, r: Array) -> MeasureResult:
        """Predict to ``t_s``, then (re-)initialise, or gate and update / miss."""
        z, r = _column(z_world), _check_cov(r)  # checked once for the steps below
        if self._initialised:
            self.predict_to(t_s)
        if not self.alive:
            self.initialise(z, r, max(t_s, self._t_s) if self._initialised else t_s)
            return MeasureResult(accepted=True, mahalanobis_sq=0.0, initialised=True)
        d2, ok = self._gate(z, r)
        if ok:
            self._kf.update(z, R=r)
            self._moments = None
        else:
            self.miss()
        return MeasureResult(accepted=ok, mahalanobis_sq=d2, initialised=False)

    def reset(self) -> None:
        self._kf = _new_filter()
        self._t_s = 0.0
        self._initialised = False
        self._moments = None


def _new_filter() -> KalmanFilter:
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.H = np.hstack([np.eye(2), np.zeros((2, 2))])
    kf.inv = _inverse_2x2  # filterpy's documented hook for the inverse of S in update()
    return kf


def _inverse_2x2(s: Array) -> Array:
    """S⁻¹ of the (2, 2) innovation covariance: [[d, -b], [-c, a]] / (ad - bc). Calling
    np.linalg.inv on a 2 x 2 costs ~10x this; a singular S raises as np.linalg.inv does."""
    (a, b), (c, d) = s.tolist()
    det = a * d - b * c
    if det == 0.0 or not math.isfinite(det):
        return np.asarray(np.linalg.inv(s), dtype=np.float64)
    return np.array([[d / det, -b / det], [-c / det, a / det]])


def predict(x: Array, p: Array, dt_s: float, accel_noise_mps2: float) -> tuple[Array, Array]:
    """Pure prediction: (F x (4,), F P Fᵀ + Q (4, 4)); a negative dt counts as 0."""
    dt = max(dt_s, 0.0)
    f, q = _transition_and_noise(dt, accel_noise_mps2)
    return f @ np.asarray(x, dtype=float).reshape(4), f @ p @ f.T + q


def predict_position(moments: Moments, dt_s: float, accel_noise_mps2: float) -> PositionPrediction:
    """Position, velocity and position covariance of :func:`predict` (module docstring:
    p' = p + dt v, A' = A + dt (B + Bᵀ) + dt² C + q dt³/3 I); a negative dt counts as 0."""
    (px, py, vx, vy), p = moments
    dt = max(dt_s, 0.0)
    dt2 = dt * dt
    qdt3 = accel_noise_mps2 * accel_noise_mps2 * (dt2 * dt / 3.0)
    p0, p1, p2, p3 = p[0], p[1], p[2], p[3]
    return PositionPrediction(
        px + dt * vx,
        py + dt * vy,
        vx,
        vy,
        p0[0] + dt * (p0[2] + p2[0]) + dt2 * p2[2] + qdt3,
        p1[0] + dt * (p1[2] + p3[0]) + dt2 * p3[2],
        p1[1] + dt * (p1[3] + p3[1]) + dt2 * p3[3] + qdt3,
    )


def position_sigma(p_pos: Array) -> float:
    """1-sigma along the worst axis of a (2, 2) position covariance."""
    (a, _), (b, c) = np.asarray(p_pos, dtype=float).tolist()
    return _worst_axis_sigma(a, b, c)


def _worst_axis_sigma(a: float, b: float, c: float) -> float:
    """√λ_max of the symmetric [[a, b], [b, c]]: λ_max = (a + c)/2 + √(((a - c)/2)² + b²)."""
    return math.sqrt(max(0.5 * (a + c) + math.hypot(0.5 * (a - c), b), 0.0))


# The checks below test floats with math.isfinite: cheaper than np.isfinite on 2 to 4
# numbers, and they run every frame.


def _column(z: Array) -> Array:
    z = np.asarray(z, dtype=float).reshape(2, 1)
    a, b = z.ravel().tolist()
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"measurement must be finite, got {[a, b]}")
    return z


def _check_cov(r: Array) -> Array:
    r = np.asarray(r, dtype=float)
    fin = math.isfinite
    if r.shape != (2, 2) or not all(fin(a) and fin(b) for a, b in r.tolist()):
        raise ValueError(f"measurement covariance must be a finite (2, 2) array, got {r!r}")
    return r
