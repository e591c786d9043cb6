"""The control tick's closed-form prediction is filterpy's prediction.

The tick asks the tracker for the escortee at *now* without stepping the filter
(kalman.predict_position on the posterior's floats); each test here compares it, or the
other float shortcuts of the per-frame path, with filterpy run on a deep copy of the
filter, over random states, covariances and time steps.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from escort_robot.config import CameraMount, TrackingConfig
from escort_robot.tracking.action_filter import HmmActionFilter
from escort_robot.tracking.kalman import (
    PositionFilter,
    position_sigma,
    predict_position,
    process_noise,
    transition,
)
from escort_robot.tracking.tracker import SubjectTracker
from escort_robot.types import Observation, Odometry, PersonDetection

TOL = 1e-9


def random_posterior(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A state (4, 1) and a symmetric positive definite P (4, 4) of tracking's scale."""
    x = rng.normal(0.0, [5.0, 5.0, 1.5, 1.5]).reshape(4, 1)
    a = rng.normal(0.0, 0.4, (4, 4))
    p = a @ a.T + np.diag(rng.uniform(1e-4, 0.5, 4))
    return x, p


def filterpy_predicted(kf: KalmanFilter, dt_s: float, accel: float) -> KalmanFilter:
    """The slow way: a copy of the filter, stepped by filterpy."""
    copied = copy.deepcopy(kf)
    dt = max(dt_s, 0.0)
    copied.predict(F=transition(dt), Q=process_noise(dt, accel))
    return copied


def test_closed_form_prediction_equals_filterpys_over_random_states_and_steps() -> None:
    rng = np.random.default_rng(11)
    kf = KalmanFilter(dim_x=4, dim_z=2)
    for _ in range(500):
        kf.x, kf.P = random_posterior(rng)
        dt = float(rng.choice([0.0, 1e-4, 0.01, 1 / 30, rng.uniform(0.0, 3.0)]))
        accel = float(rng.uniform(0.1, 3.0))
        pred = predict_position((kf.x.ravel().tolist(), kf.P.tolist()), dt, accel)
        ref = filterpy_predicted(kf, dt, accel)
        x, p = ref.x.ravel(), ref.P
        assert (pred.x_m, pred.y_m, pred.vx_mps, pred.vy_mps) == pytest.approx(tuple(x), abs=TOL)
        assert (pred.var_x_m2, pred.cov_xy_m2, pred.var_y_m2) == pytest.approx(
            (p[0, 0], p[1, 0], p[1, 1]), abs=TOL
        )
        worst = math.sqrt(np.linalg.eigvalsh(p[:2, :2])[-1])
        assert pred.sigma_m == pytest.approx(worst, abs=TOL)


def test_a_negative_step_predicts_nothing() -> None:
    rng = np.random.default_rng(2)
    x, p = random_posterior(rng)
    moments = (x.ravel().tolist(), p.tolist())
    assert predict_position(moments, -0.5, 1.5) == predict_position(moments, 0.0, 1.5)
    assert predict_position(moments, 0.0, 1.5)[:4] == pytest.approx(x.ravel().tolist())


def walked_filter(rng: np.random.Generator, frames: int) -> PositionFilter:
    f = PositionFilter.from_config(TrackingConfig())
    for k in range(frames):
        t = k / 30.0 + float(rng.uniform(0.0, 0.01))  # uneven frame spacing
        z = np.array([1.2 * t, 0.3 * t]) + rng.normal(0.0, 0.05, 2)
        r = np.diag(rng.uniform(0.005, 0.05, 2))
        f.measure(t, z, r)
    return f


def test_the_filters_per_tick_prediction_equals_filterpys_along_a_track() -> None:
    rng = np.random.default_rng(5)
    for frames in (1, 2, 5, 40):
        f = walked_filter(rng, frames)
        for _ in range(20):
            t = f.time_s + float(rng.uniform(-0.05, 2.0))
            pred = f.predicted_position(t)
            ref = filterpy_predicted(f._kf, t - f.time_s, f.accel_noise_mps2)
            assert pred[:4] == pytest.approx(tuple(ref.x.ravel()), abs=TOL)
            assert (pred.var_x_m2, pred.cov_xy_m2, pred.var_y_m2) == pytest.approx(
                (ref.P[0, 0], ref.P[1, 0], ref.P[1, 1]), abs=TOL
            )
            x_slow, p_slow = f.predicted(t)  # the array form agrees too
            np.testing.assert_allclose(x_slow, ref.x.ravel(), atol=TOL)
            np.testing.assert_allclose(p_slow, ref.P, atol=TOL)


def test_updates_with_the_closed_form_inverse_equal_filterpys_own() -> None:
    """PositionFilter swaps filterpy's np.linalg.inv for a 2 x 2 closed form: the
    filter's path through a noisy walk is that of a stock filterpy filter."""
    rng = np.random.default_rng(8)
    cfg = TrackingConfig()
    f = PositionFilter.from_config(cfg)
    stock = KalmanFilter(dim_x=4, dim_z=2)
    stock.H = np.hstack([np.eye(2), np.zeros((2, 2))])
    t_prev = 0.0
    for k in range(120):
        t = k / 30.0
        z = np.array([1.0 * t, math.sin(t)]) + rng.normal(0.0, 0.08, 2)
        r = np.diag(rng.uniform(0.005, 0.05, 2))
        result = f.measure(t, z, r)
        if k == 0:
            stock.x, stock.P = f._kf.x.copy(), f._kf.P.copy()
        else:
            dt = t - t_prev
            stock.predict(F=transition(dt), Q=process_noise(dt, cfg.accel_noise_mps2))
            y = z.reshape(2, 1) - stock.H @ stock.x
            s = stock.H @ stock.P @ stock.H.T + r
            d2 = float((y.T @ np.linalg.solve(s, y)).item())
            assert result.mahalanobis_sq == pytest.approx(d2, rel=1e-9)
            if d2 <= f.gate_threshold:
                stock.update(z.reshape(2, 1), R=r)
            assert result.accepted == (d2 <= f.gate_threshold)
        t_prev = t
        np.testing.assert_allclose(f._kf.x, stock.x, atol=TOL)
        np.testing.assert_allclose(f._kf.P, stock.P, atol=TOL)


def test_worst_axis_sigma_is_the_largest_eigenvalue() -> None:
    rng = np.random.default_rng(9)
    for _ in range(200):
        a = rng.normal(0.0, 1.0, (2, 2))
        p = a @ a.T
        assert position_sigma(p) == pytest.approx(math.sqrt(np.linalg.eigvalsh(p)[-1]), abs=TOL)


def test_the_trackers_estimate_is_the_robot_frame_view_of_filterpys_prediction() -> None:
    """Gap, bearing, gap rate and gap sigma at a tick, from a filterpy copy by hand."""
    mount = CameraMount()
    cfg = TrackingConfig()
    tracker = SubjectTracker(cfg, mount, 0.3)
    rng = np.random.default_rng(4)
    for k in range(30):
        t = k / 30.0
        pose = Odometry(t, 0.8 * t, 0.1 * t, 0.05 * t, 0.8, 0.05)
        box = tracker.camera.project_person(-2.5 - 0.02 * k, 0.2, 1.7)
        assert tracker.observe(Observation(t, k, PersonDetection(box, 0.9)), pose)
    f = tracker.position_filter
    for _ in range(50):
        now = f.time_s + float(rng.uniform(0.0, 0.5))
        pose = Odometry(now, *rng.normal(0.0, [1.0, 1.0, 0.5]), float(rng.uniform(0, 1.2)), 0.0)
        est = tracker.estimate(now, pose)
        ref = filterpy_predicted(f._kf, now - f.time_s, cfg.accel_noise_mps2)
        px, py, vx, vy = ref.x.ravel()
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        rel = np.array([px - pose.x_m, py - pose.y_m])
        x_r, y_r = np.array([[c, s], [-s, c]]) @ rel
        gap = math.hypot(x_r, y_r)
        u = rel / gap
        gap_rate = float(u @ (np.array([vx, vy]) - pose.linear_mps * np.array([c, s])))
        gap_sigma = math.sqrt(float(u @ ref.P[:2, :2] @ u))
        assert (est.x_m, est.y_m, est.gap_m) == pytest.approx((x_r, y_r, gap), abs=TOL)
        assert est.bearing_rad == pytest.approx(math.atan2(y_r, -x_r), abs=TOL)
        assert est.gap_rate_mps == pytest.approx(gap_rate, abs=TOL)
        assert est.gap_sigma_m == pytest.approx(min(gap_sigma, cfg.max_position_sigma_m), abs=TOL)
        sigma = math.sqrt(np.linalg.eigvalsh(ref.P[:2, :2])[-1])
        confidence = min(max(1.0 - sigma / cfg.max_position_sigma_m, 0.0), 1.0)
        assert est.confidence == pytest.approx(confidence, abs=TOL)


def test_the_lost_position_holds_still_however_often_it_is_asked() -> None:
    tracker = SubjectTracker(TrackingConfig(), CameraMount(), 0.3)
    pose = Odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    for k in range(10):
        box = tracker.camera.project_person(-2.5, 0.0, 1.7)
        tracker.observe(Observation(k / 30.0, k, PersonDetection(box, 0.9)), pose)
    first = tracker.estimate(30.0, pose)  # long lost
    later = [tracker.estimate(30.0 + k, pose) for k in range(1, 5)]
    assert not first.seen and first.confidence == 0.0
    assert all((e.x_m, e.y_m) == (first.x_m, first.y_m) for e in later)
    assert first.x_m == pytest.approx(-2.5, abs=0.3)


def numpy_hmm_step(
    belief: np.ndarray, obs: np.ndarray, frames: float, first: bool, hmm: HmmActionFilter
) -> np.ndarray:
    """The HMM's forward step as the module docstring writes it, in numpy."""
    lam = (3.0 * hmm.stay_probability - 1.0) / 2.0
    prior = 1.0 / 3.0 + lam**frames * (belief - 1.0 / 3.0)
    weight = hmm.evidence_exponent * (1.0 if first else min(frames, 1.0))
    post = prior * np.maximum(obs, hmm.likelihood_floor) ** weight
    return post / post.sum()


def test_the_float_action_filter_follows_the_numpy_forward_algorithm() -> None:
    rng = np.random.default_rng(6)
    hmm = HmmActionFilter(0.97, 0.1, evidence_exponent=0.25)
    belief = np.full(3, 1.0 / 3.0)
    for k in range(300):
        obs = rng.dirichlet(np.ones(3) * 0.5)
        dt = float(rng.choice([0.0, 1 / 30, 1 / 15, rng.uniform(0.0, 0.5)]))
        belief = numpy_hmm_step(belief, obs, dt * 30.0, k == 0, hmm)
        hmm.update(tuple(float(v) for v in obs), dt)
        assert hmm.probs == pytest.approx(tuple(belief), abs=TOL)
        best = int(np.argmax(belief))
        assert hmm.action == best or belief[best] - belief[int(hmm.action)] < hmm.hysteresis


def test_unusable_measurements_are_still_refused_with_a_clear_message() -> None:
    f = PositionFilter.from_config(TrackingConfig())
    f.initialise(np.array([1.0, 2.0]), np.eye(2) * 0.01, 0.0)
    with pytest.raises(ValueError, match="finite"):
        f.gate(np.array([math.inf, 0.0]), np.eye(2) * 0.01)
    with pytest.raises(ValueError, match="covariance"):
        f.measure(0.1, np.array([1.0, 2.0]), np.array([[math.nan, 0.0], [0.0, 1.0]]))
