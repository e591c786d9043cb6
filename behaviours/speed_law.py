"""The venue's slow-down law: target speed as a function of the gap to the escortee.

With s = clamp((gap - follow_gap) / (lag_gap - follow_gap), 0, 1) and
Δv = cruise - creep (see :class:`escort_robot.config.SlowdownConfig`):

    linear:    v = cruise - Δv * s
    quadratic: v = cruise - Δv * s**2      (gentle at first, steep near lag_gap)
    sqrt:      v = cruise - Δv * sqrt(s)   (eager at first: frail escortees)

Every law is continuous, non-increasing in the gap, equals the cruise speed at
gap <= follow_gap_m and the creep speed at gap >= lag_gap_m.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from escort_robot.config import EscortConfig

# Shape functions f: [0, 1] -> [0, 1], increasing, f(0) = 0, f(1) = 1.
_SHAPES: dict[str, Callable[[float], float]] = {
    "linear": lambda s: s,
    "quadratic": lambda s: s * s,
    "sqrt": math.sqrt,
}


def slowdown_speed(gap_m: float, cfg: EscortConfig) -> float:
    """Target linear speed (m/s, >= 0) for an escortee ``gap_m`` behind the robot.

    A non-finite gap (the tracker lost its numbers) gives the creep speed: the most
    cautious speed that still keeps the escort going until the halt rules take over.
    """
    return SlowdownLaw(cfg)(gap_m)


class SlowdownLaw:
    """:func:`slowdown_speed` for one configuration, its numbers read once.

    The state machine asks it every slowing tick; reading the frozen configuration's
    four numbers, its law and the shape each time costs a real-time tick several µs
    (each is an object of its own that the cache has lost since the last tick)."""

    def __init__(self, cfg: EscortConfig) -> None:
        self._cruise = cfg.cruise_speed_mps
        self._creep = cfg.min_creep_speed_mps
        self._follow_m = cfg.follow_gap_m
        self._span_m = cfg.lag_gap_m - cfg.follow_gap_m
        self._shape = _SHAPES[cfg.slowdown.law]

    def __call__(self, gap_m: float) -> float:
        cruise, creep = self._cruise, self._creep
        if not math.isfinite(gap_m):
            return creep
        span_m = self._span_m
        if span_m <= 0.0:
            # Degenerate configuration (load_config rejects it): a step at follow_gap_m.
            return cruise if gap_m <= self._follow_m else creep
        s = min(max((gap_m - self._follow_m) / span_m, 0.0), 1.0)
        speed = cruise - (cruise - creep) * self._shape(s)
        return max(speed, 0.0)
