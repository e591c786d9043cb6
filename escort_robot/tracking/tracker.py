"""The escortee tracker: Observations in, an Estimate for any instant out.

Per camera frame, :meth:`SubjectTracker.observe` turns the subject's box (or a measured
distance plus the box's bearing) into a robot-frame floor position, moves it into the
world frame with the base pose at capture time and feeds the :class:`PositionFilter`
(gated; a lost track re-initialises). The network's action probabilities go to the
action filter. Per control tick, :meth:`SubjectTracker.estimate` predicts the world
state to *now* without touching the filter and expresses it in the robot frame of the
pose at *now*.

Re-acquisition. Once the escortee has gone unseen (no accepted measurement for
``max_perception_age_s``), a single box no longer restarts the track: the boxes go to a
candidate filter instead, and only ``tracking.reacquire_frames`` consecutive boxes, each
inside the candidate's gate, hand the candidate over as the track (M-of-M track
initiation). A frame without a usable subject, or a box outside the candidate's gate,
starts the count again. The first track after :meth:`reset` starts at once (the
operator's enrolment chose that person). Why: after an occlusion the coasting track's
gate is wide, and a stranger matched for three or four frames used to pull it metres
away, where the escortee's own boxes were then gated out (the demo, 640×360, traced in
docs/tracking.md).

Range (geometry.py). The camera model carries the detector's box bias (the
``tracking.box_*`` keys, or the model folder's measured calibration, calibration.py:
where its box edges lie against head and feet, its box width of a close person), and
the escortee's own height is learned at acquisition: the median height of the first
``HEIGHT_LEARN_BOXES`` accepted boxes with head and feet well inside the image (the
floor range times the box's angular height, :meth:`RearCamera.height_from_box`), so that
the head-row range of a box cut at the feet, and the height range fused with the floor
range, are this person's rather than an average adult's. Until then, and after
:meth:`reset`, ``tracking.person_height_m``.

The real-image detector's box. Where perception reports the real-image detector's box
of the subject (``PersonDetection.real_box``: the kept box itself, or the one overlapping
the dense head's) and both boxes show the feet, the range comes from that box with no
insets: on the escorts of the network fuzz its whole boxes range the escortee truer than
the dense head's calibrated ones, while a box cut by the border ranges better as the
dense head draws it (docs/tracking.md, "The real detector's box for range").

Measurement noise, robot frame: range std σ_r = max(range_noise_fraction · range,
geometry's sigma hint) along the camera->person ray, ``lateral_noise_m`` across it;
rotated into the world frame by (yaw + ray angle): R = Rot Diag(σ_r², σ_l²) Rotᵀ.

Gap rate (the robot-escortee distance's rate of change, positive while it grows):
with b the base position, p and v the escortee's world position and velocity, u the
unit vector b->p and the base moving along its heading at ``linear_mps``,

    d|p - b|/dt = u · (v - linear_mps (cos yaw, sin yaw))

(turning in place moves no point of the base centre, so it does not enter).

Before any measurement, and while the track is lost, the estimate has seen=False and
confidence 0. Before any measurement its position, gap, bearing and gap rate are all
0.0 (never NaN or inf: consumers must check ``seen``); while lost it reports the
position at which the track was lost, standing still (no endless extrapolation), with
``gap_sigma_m`` = ``max_position_sigma_m``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from escort_robot.config import CameraMount, TrackingConfig
from escort_robot.tracking.action_filter import (
    FRAME_PERIOD_S,
    ActionFilter,
    EmaActionFilter,
    HmmActionFilter,
)
from escort_robot.tracking.calibration import BoxCalibration, box_bias
from escort_robot.tracking.geometry import BoxBias, GeometryError, RearCamera
from escort_robot.tracking.kalman import (
    Moments,
    PositionFilter,
    PositionPrediction,
    predict_position,
)
from escort_robot.types import BoxPx, Estimate, Observation, Odometry, PersonDetection

Array = NDArray[np.float64]

# Whole-person boxes whose median height becomes the escortee's (module docstring): about
# a second of frames, few enough to be done while the escort sets off.
HEIGHT_LEARN_BOXES = 30
# Heights outside this band are a box of something else (a child, a trolley, two people).
LEARNED_HEIGHT_RANGE_M = (1.3, 2.2)


def make_action_filter(tracking: TrackingConfig) -> ActionFilter:
    """The action filter the configuration names."""
    if tracking.action_filter == "hmm":
        return HmmActionFilter(
            tracking.action_stay_probability,
            tracking.action_hysteresis,
            evidence_exponent=tracking.action_evidence_exponent,
        )
    return EmaActionFilter(tracking.action_ema_alpha, tracking.action_hysteresis)


def _check_pose(pose: Odometry) -> None:
    fin = math.isfinite  # every frame and tick: no generator
    if not (fin(pose.x_m) and fin(pose.y_m) and fin(pose.yaw_rad) and fin(pose.linear_mps)):
        raise ValueError(f"odometry pose must be finite, got {pose}")


class SubjectTracker:
    """Kalman filter on the escortee's world position plus the action filter."""

    def __init__(
        self,
        tracking: TrackingConfig,
        camera: CameraMount,
        max_perception_age_s: float,
        box_calibration: BoxCalibration | None = None,
    ) -> None:
        if not max_perception_age_s > 0.0:
            raise ValueError(f"max_perception_age_s must be > 0, got {max_perception_age_s}")
        self.tracking = tracking
        # The configuration's tracking.box_* keys, else the model's measured calibration.
        self.camera = RearCamera.from_mount(
            camera, box_bias(tracking, box_calibration), tracking.bottom_cut_band_fraction
        )
        # The real-image detector's boxes, ranged where they and the kept box show the
        # feet: no insets (its boxes are tight on head and feet; module docstring).
        self.real_camera = RearCamera.from_mount(
            camera,
            BoxBias(0.0, 0.0, self.camera.box_bias.width_m),
            tracking.bottom_cut_band_fraction,
        )
        self.max_perception_age_s = max_perception_age_s
        # Read by estimate() every tick: looked up once (the configuration is frozen).
        self._lost_sigma_m = tracking.max_position_sigma_m
        self._filter = PositionFilter.from_config(tracking)
        self._actions = make_action_filter(tracking)
        self.reset()

    def reset(self) -> None:
        """Forget the escortee: no track, uniform action probabilities."""
        self._filter.reset()
        self._actions.reset()
        self._last_accept_s: float | None = None
        # The last accepted posterior, (t, its moments), and where coasting from it
        # crosses the loss threshold (found once per posterior: _position_when_lost).
        self._last_posterior: tuple[float, Moments] | None = None
        self._lost_at: tuple[float, float] | None = None
        self._last_action_s: float | None = None
        self.rejected_measurements = 0  # gated out since the last accepted one
        self.unusable_boxes = 0  # boxes geometry could not turn into a position
        # Re-acquisition (module docstring): the candidate's consecutive boxes so far (0:
        # no candidate) and the filter they feed, swapped with the track's on handover.
        self._candidate_boxes = 0
        self._candidate = PositionFilter.from_config(self.tracking)
        self._heights_m: list[float] = []  # learned-height samples (module docstring)
        self.person_height_m = self.tracking.person_height_m

    @property
    def position_filter(self) -> PositionFilter:
        """The world-frame filter (read its state; do not step it from outside)."""
        return self._filter

    @property
    def action_filter(self) -> ActionFilter:
        return self._actions

    # ------------------------------------------------------------------ per frame

    def observe(self, obs: Observation, pose: Odometry) -> bool:
        """Fold in one frame; ``pose`` is the base pose at ``obs.stamp_s``.

        True when a position measurement was accepted; False when the subject was absent,
        its box unusable, or the measurement gated out as impossible. A non-finite pose
        is a ValueError: it is an odometry fault, not an observation problem.
        """
        _check_pose(pose)
        self._observe_actions(obs)
        z_robot = self._measure_robot_frame(obs)
        if z_robot is None:
            self._candidate_boxes = 0  # the candidate's boxes must be consecutive
            self._coast(obs.stamp_s)
            return False
        (x_r, y_r), sigma_hint = z_robot
        z_world, r_world = self._to_world(x_r, y_r, sigma_hint, pose)
        if self._reacquiring(obs.stamp_s):
            if not self._candidate_confirms(obs.stamp_s, z_world, r_world):
                self._coast(obs.stamp_s)
                return False
        else:
            result = self._filter.measure(obs.stamp_s, z_world, r_world)
            if not result.accepted:
                self.rejected_measurements += 1
                return False
        self.rejected_measurements = 0
        self._last_accept_s = obs.stamp_s
        f = self._filter
        self._last_posterior = (f.time_s, f.moments)
        self._lost_at = None
        if obs.subject is not None:
            self._learn_height(obs.subject.box)
        return True

    def _learn_height(self, box: BoxPx) -> None:
        """One accepted box towards the escortee's height (module docstring)."""
        if len(self._heights_m) >= HEIGHT_LEARN_BOXES:
            return
        try:
            h = self.camera.height_from_box(box)
        except GeometryError:
            return
        lo, hi = LEARNED_HEIGHT_RANGE_M
        if h is None or not lo <= h <= hi:
            return
        self._heights_m.append(h)
        if len(self._heights_m) == HEIGHT_LEARN_BOXES:
            self.person_height_m = float(np.median(self._heights_m))

    def _reacquiring(self, stamp_s: float) -> bool:
        """The escortee was tracked once and has gone unseen since: boxes must confirm."""
        if self.tracking.reacquire_frames <= 1 or self._last_accept_s is None:
            return False
        return stamp_s - self._last_accept_s > self.max_perception_age_s

    def _candidate_confirms(self, stamp_s: float, z_world: Array, r_world: Array) -> bool:
        """Fold one box into the re-acquisition candidate; True once it has
        ``reacquire_frames`` consecutive consistent boxes (it then becomes the track)."""
        c = self._candidate
        consistent = False
        if self._candidate_boxes:
            c.predict_to(stamp_s)
            consistent = c.gate(z_world, r_world)[1]
        if consistent:
            c.update(z_world, r_world)
            self._candidate_boxes += 1
        else:
            c.initialise(z_world, r_world, stamp_s)
            self._candidate_boxes = 1
        if self._candidate_boxes < self.tracking.reacquire_frames:
            return False
        self._filter, self._candidate = c, self._filter
        self._candidate_boxes = 0
        return True

    def _observe_actions(self, obs: Observation) -> None:
        if obs.action_probs is None:
            return  # no classifier output: leave the filter as it is
        dt = FRAME_PERIOD_S if self._last_action_s is None else obs.stamp_s - self._last_action_s
        self._actions.update(obs.action_probs, dt)
        self._last_action_s = obs.stamp_s

    def _measure_robot_frame(self, obs: Observation) -> tuple[tuple[float, float], float] | None:
        """((x_m, y_m), range_sigma_hint_m) in the robot frame, or None when unusable."""
        if obs.subject is None:
            return None
        box = obs.subject.box
        try:
            d = obs.subject_distance_m
            if d is not None and math.isfinite(d) and d > 0.0:
                xy = self.camera.position_from_distance(box, d, self.person_height_m)
                return xy, 0.0
            camera, box = self._range_box(obs.subject)
            x, y, sigma = camera.ground_position_from_box(
                box, self.person_height_m, self.tracking.range_offset_m
            )
            return (x, y), sigma
        except GeometryError:
            self.unusable_boxes += 1
            return None

    def _range_box(self, subject: PersonDetection) -> tuple[RearCamera, BoxPx]:
        """The camera model and box the subject is ranged with (module docstring): the
        real-image detector's box of them where it and the kept box both show the feet,
        else the kept box with the model's calibration."""
        real = subject.real_box
        if (
            real is not None
            and self.real_camera.feet_in_view(real)
            and self.camera.feet_in_view(subject.box)
        ):
            return self.real_camera, real
        return self.camera, subject.box

    def _coast(self, stamp_s: float) -> None:
        if self._filter.initialised:
            self._filter.predict_to(stamp_s)
            self._filter.miss()

    def _to_world(
        self, x_r: float, y_r: float, sigma_hint_m: float, pose: Odometry
    ) -> tuple[Array, Array]:
        """Robot-frame point -> world point (2,) and its covariance (2, 2)."""
        ray_x, ray_y = x_r - self.camera.offset_x_m, y_r  # camera -> person
        rng = math.hypot(ray_x, ray_y)
        sigma_r = max(self.tracking.range_noise_fraction * rng, sigma_hint_m)
        sigma_l = self.tracking.lateral_noise_m
        # R = Rot(a) Diag(σ_r², σ_l²) Rot(a)ᵀ with a = yaw + ray angle, written out (on
        # floats: numpy costs more than the arithmetic on a 2 x 2).
        a = pose.yaw_rad + math.atan2(ray_y, ray_x)
        ca, sa = math.cos(a), math.sin(a)
        vr, vl = sigma_r * sigma_r, sigma_l * sigma_l
        r_xy = ca * sa * (vr - vl)
        r_world = np.array(
            [[ca * ca * vr + sa * sa * vl, r_xy], [r_xy, sa * sa * vr + ca * ca * vl]]
        )
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        z_world = np.array([pose.x_m + c * x_r - s * y_r, pose.y_m + s * x_r + c * y_r])
        return z_world, r_world

    def predicted_box(self, estimate: Estimate) -> BoxPx | None:
        """Where ``estimate`` (this tracker's, robot frame) puts the escortee in the camera
        image (camera pixels, the one camera model): the box the associator gates with.
        None when the estimate has not seen them or the box falls off the image."""
        if not estimate.seen:
            return None
        try:  # a box shows the near side, range_offset_m short of the centre
            # The escortee's own height once learned (the tracker ranges with it too).
            box = self.camera.project_person(
                estimate.x_m, estimate.y_m, self.person_height_m, self.tracking.range_offset_m
            )
        except GeometryError:
            return None
        return self.camera.clip(box)

    # ------------------------------------------------------------------ per tick

    def _position_when_lost(self, now_s: float) -> tuple[float, float]:
        """Predicted position at the instant the coasting 1-sigma crossed the loss threshold.

        Coasting from the last accepted posterior is deterministic and its sigma grows
        monotonically, so bisection finds that instant; freezing there keeps the reported
        gap continuous instead of extrapolating forever. The instant depends on the
        posterior alone, so it is found once per posterior (to 2⁻⁴⁰ of the first bracket).
        """
        if self._lost_at is not None:
            return self._lost_at
        assert self._last_posterior is not None
        t0, moments = self._last_posterior
        q = self.tracking.accel_noise_mps2
        lost_sigma = self.tracking.max_position_sigma_m
        lo, hi = t0, max(now_s, t0)
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if predict_position(moments, mid - t0, q).sigma_m <= lost_sigma:
                lo = mid
            else:
                hi = mid
        at = predict_position(moments, lo - t0, q)
        self._lost_at = (at.x_m, at.y_m)
        return self._lost_at

    def estimate(self, now_s: float, pose: Odometry) -> Estimate:
        """The escortee at ``now_s`` in the robot frame of ``pose`` (the pose at now_s).

        Runs every control tick: on floats, from the filter's closed-form prediction
        (kalman.py), without stepping or copying the filter.
        """
        _check_pose(pose)
        if not math.isfinite(now_s):
            raise ValueError(f"now_s must be finite, got {now_s}")
        actions = self._actions
        probs, action = actions.probs, actions.action
        age = math.inf if self._last_accept_s is None else max(now_s - self._last_accept_s, 0.0)
        lost_sigma = self._lost_sigma_m
        if self._last_posterior is None or not self._filter.initialised:
            return Estimate(
                stamp_s=now_s,
                seen=False,
                gap_m=0.0,
                bearing_rad=0.0,
                gap_rate_mps=0.0,
                x_m=0.0,
                y_m=0.0,
                action_probs=probs,
                action=action,
                measurement_age_s=age,
                confidence=0.0,
                gap_sigma_m=lost_sigma,
                rejected_measurements=self.rejected_measurements,
            )
        pred = self._filter.predicted_position(now_s)
        sigma = pred.sigma_m
        alive = sigma <= lost_sigma
        if not alive:  # lost: where the track was when it was lost, standing still
            px, py = self._position_when_lost(now_s)
            pred = PositionPrediction(px, py, 0.0, 0.0, lost_sigma**2, 0.0, lost_sigma**2)
        # The escortee relative to the base, in the world and in the robot frame
        # (rotated by -yaw); u is the unit vector base -> escortee.
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        rel_x, rel_y = pred.x_m - pose.x_m, pred.y_m - pose.y_m
        x_r, y_r = c * rel_x + s * rel_y, -s * rel_x + c * rel_y
        gap = math.hypot(x_r, y_r)
        ux, uy = (rel_x / gap, rel_y / gap) if gap > 1e-9 else (0.0, 0.0)
        v = pose.linear_mps
        gap_rate = ux * (pred.vx_mps - v * c) + uy * (pred.vy_mps - v * s)
        if gap > 1e-9:  # uᵀ P_pos u
            var = ux * ux * pred.var_x_m2 + 2.0 * ux * uy * pred.cov_xy_m2 + uy * uy * pred.var_y_m2
            gap_sigma = math.sqrt(max(var, 0.0))
        else:
            gap_sigma = sigma
        confidence = min(max(1.0 - sigma / lost_sigma, 0.0), 1.0) if alive else 0.0
        # By position, in the field order (every tick): passing the tick's records by
        # keyword costs its real-time tick several µs (docs/benchmarks.md, "The tick,
        # lighter still"); tests/tracking compare them field by field.
        return Estimate(
            now_s,  # stamp_s
            alive and age <= self.max_perception_age_s,  # seen
            gap,  # gap_m
            math.atan2(y_r, -x_r),  # bearing_rad
            gap_rate,  # gap_rate_mps
            x_r,  # x_m
            y_r,  # y_m
            probs,  # action_probs
            action,
            age,  # measurement_age_s
            confidence,
            min(gap_sigma, lost_sigma) if alive else lost_sigma,  # gap_sigma_m
            self.rejected_measurements,
        )
