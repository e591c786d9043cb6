"""Smoothing of the network's (following, lagging, stopping) probabilities.

Both filters keep their output a probability distribution (every entry in [0, 1],
sum 1 to within float rounding) whatever they are fed, and decide an action with
hysteresis: the decision moves to a new class only when that class's smoothed
probability leads the current decision's by at least ``hysteresis``.

``HmmActionFilter`` is the forward algorithm of a 3-state hidden Markov model whose
transition matrix is sticky: the action persists from one 1/30 s frame to the next
with probability p and moves to each other action with (1 - p)/2. That matrix is
T = (1/3) 11ᵀ + λ (I - (1/3) 11ᵀ) with λ = (3p - 1)/2, so for a gap of n frames
(n = dt · 30, any real n >= 0) T^n has the same form with λ^n, and the prediction is

    prior = 1/3 + λ^n (belief - 1/3)                      (decays towards uniform)
    belief = prior ⊙ max(probs, floor)^(κ min(n, 1)) / Σ  (network output as likelihood)

The floor caps how much one confident frame can say; κ <= 1 tempers the evidence,
because consecutive outputs of a windowed network are far from independent; the
min(n, 1) keeps a stream faster than 30 fps from counting each frame in full.

``EmaActionFilter`` is an exponential moving average with a per-frame weight α,
a = 1 - (1 - α)^min(n, 1), renormalised; it holds its value through gaps.

Input cleaning: NaN, inf, a wrong length, or an entry below -1e-6 makes a frame
unusable (ignored, counted in ``rejected_inputs``); tiny negatives are clipped to 0;
a vector that does not sum to 1 is renormalised (counted in ``renormalised_inputs``).
A frame at the same instant as the last (dt = 0) carries no weight; a negative or
non-finite dt is taken as one nominal frame (counted in ``bad_dt_inputs``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from escort_robot.types import N_ACTIONS, Action

FRAME_PERIOD_S = 1.0 / 30.0  # the network's frame rate, which p and α refer to
LIKELIHOOD_FLOOR = 0.01
EVIDENCE_EXPONENT = 0.25  # chosen by escort_robot.studies.action_filter (docs/tracking.md)
_NEG_TOL = 1e-6
_SUM_TOL = 1e-6

Probs = tuple[float, float, float]
# The filters' arithmetic is on Python floats, written out for the three actions: it runs
# every frame, and numpy (or a loop) costs more than the arithmetic on three numbers.
Vector = list[float]
UNIFORM: Probs = (1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0)


class ActionFilter(Protocol):
    """What the tracker needs from an action filter."""

    rejected_inputs: int
    renormalised_inputs: int
    bad_dt_inputs: int

    @property
    def probs(self) -> Probs: ...

    @property
    def action(self) -> Action: ...

    def update(self, probs: Sequence[float] | None, dt_s: float) -> Probs: ...

    def reset(self) -> None: ...


class _HysteresisFilter:
    """Input cleaning, output guarding and the hysteresis decision; subclasses smooth."""

    def __init__(self, hysteresis: float) -> None:
        if not 0.0 <= hysteresis < 1.0:
            raise ValueError(f"hysteresis must be in [0, 1), got {hysteresis}")
        self.hysteresis = hysteresis
        self.rejected_inputs = 0
        self.renormalised_inputs = 0
        self.bad_dt_inputs = 0
        self.reset()

    def reset(self) -> None:
        self._belief: Vector = [1.0 / N_ACTIONS] * N_ACTIONS
        self._action = Action.FOLLOWING  # the escort starts with the escortee following
        self._decided = False  # the first real evidence sets the action without hysteresis

    @property
    def probs(self) -> Probs:
        b = self._belief
        return b[0], b[1], b[2]

    @property
    def action(self) -> Action:
        return self._action

    def update(self, probs: Sequence[float] | None, dt_s: float) -> Probs:
        """Fold in one frame's probabilities (None: no output this frame) after dt_s."""
        if math.isfinite(dt_s) and dt_s >= 0.0:
            frames = dt_s / FRAME_PERIOD_S
        else:
            self.bad_dt_inputs += 1
            frames = 1.0  # unknown spacing: assume the nominal frame rate
        obs = None if probs is None else self._clean(probs)
        self._belief = _as_distribution(self._step(obs, frames), fallback=self._belief)
        if obs is not None or self._decided:
            self._decide()
        return self.probs

    def _step(self, obs: Vector | None, frames: float) -> Vector:
        raise NotImplementedError

    def _clean(self, probs: Sequence[float]) -> Vector | None:
        values: Sequence[float]
        if type(probs) is tuple and all(type(v) is float for v in probs):
            values = probs  # the network's output: no numpy needed
        else:
            try:
                values = np.asarray(probs, dtype=float).reshape(-1).tolist()
            except (TypeError, ValueError):
                self.rejected_inputs += 1
                return None
        if len(values) != N_ACTIONS:
            self.rejected_inputs += 1
            return None
        p0, p1, p2 = values
        fin = math.isfinite
        if not (fin(p0) and fin(p1) and fin(p2)) or min(p0, p1, p2) < -_NEG_TOL:
            self.rejected_inputs += 1
            return None
        p0, p1, p2 = max(p0, 0.0), max(p1, 0.0), max(p2, 0.0)
        total = p0 + p1 + p2
        if not total > 0.0:
            self.rejected_inputs += 1
            return None
        if abs(total - 1.0) > _SUM_TOL:
            self.renormalised_inputs += 1
        return [p0 / total, p1 / total, p2 / total]

    def _decide(self) -> None:
        b = self._belief
        best = Action.FOLLOWING  # argmax, the first of equals
        if b[1] > b[best]:
            best = Action.LAGGING
        if b[2] > b[best]:
            best = Action.STOPPING
        if not self._decided:
            self._action, self._decided = best, True
        elif best != self._action:
            lead = b[best] - b[self._action]
            if lead >= self.hysteresis:
                self._action = best


class HmmActionFilter(_HysteresisFilter):
    """Forward algorithm of a sticky 3-state HMM (see the module docstring)."""

    def __init__(
        self,
        stay_probability: float,
        hysteresis: float,
        evidence_exponent: float = EVIDENCE_EXPONENT,
        likelihood_floor: float = LIKELIHOOD_FLOOR,
    ) -> None:
        if not 1.0 / 3.0 <= stay_probability < 1.0:
            raise ValueError(f"stay_probability must be in [1/3, 1), got {stay_probability}")
        if not 0.0 < evidence_exponent <= 1.0:
            raise ValueError(f"evidence_exponent must be in (0, 1], got {evidence_exponent}")
        if not 0.0 < likelihood_floor < 1.0:
            raise ValueError(f"likelihood_floor must be in (0, 1), got {likelihood_floor}")
        self.stay_probability = stay_probability
        self.evidence_exponent = evidence_exponent
        self.likelihood_floor = likelihood_floor
        self._lambda = (3.0 * stay_probability - 1.0) / 2.0  # second eigenvalue of T
        super().__init__(hysteresis)

    def _step(self, obs: Vector | None, frames: float) -> Vector:
        third = 1.0 / N_ACTIONS
        decay = self._lambda**frames
        b0, b1, b2 = self._belief
        # Tⁿᵀ belief
        p0, p1, p2 = (
            third + decay * (b0 - third),
            third + decay * (b1 - third),
            third + decay * (b2 - third),
        )
        if obs is None:
            return [p0, p1, p2]
        # The very first frame counts in full whatever its dt (there is nothing to double-count).
        w = self.evidence_exponent * (min(frames, 1.0) if self._decided else 1.0)
        f = self.likelihood_floor
        o0, o1, o2 = obs
        return [p0 * max(o0, f) ** w, p1 * max(o1, f) ** w, p2 * max(o2, f) ** w]


class EmaActionFilter(_HysteresisFilter):
    """Renormalised exponential moving average (see the module docstring)."""

    def __init__(self, alpha: float, hysteresis: float) -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        self.alpha = alpha
        super().__init__(hysteresis)

    def _step(self, obs: Vector | None, frames: float) -> Vector:
        if obs is None:
            return self._belief
        if not self._decided:
            return obs  # start from the first real frame, not from uniform
        a = 1.0 - (1.0 - self.alpha) ** min(frames, 1.0)
        (b0, b1, b2), (o0, o1, o2) = self._belief, obs
        return [(1.0 - a) * b0 + a * o0, (1.0 - a) * b1 + a * o1, (1.0 - a) * b2 + a * o2]


def _as_distribution(v: Vector, fallback: Vector) -> Vector:
    """Clip to >= 0 and normalise; keep ``fallback`` if that is impossible (never NaN)."""
    fin = math.isfinite
    v0, v1, v2 = v
    v0 = max(v0, 0.0) if fin(v0) else 0.0
    v1 = max(v1, 0.0) if fin(v1) else 0.0
    v2 = max(v2, 0.0) if fin(v2) else 0.0
    total = v0 + v1 + v2
    if not (total > 0.0 and fin(total)):
        return list(fallback)
    return [v0 / total, v1 / total, v2 / total]
