"""Action-probability filters: always a distribution, hysteresis, variable dt, the study."""

from __future__ import annotations

import math

import numpy as np
import pytest

from escort_robot.config import TrackingConfig
from escort_robot.studies import action_filter as study
from escort_robot.tracking.action_filter import (
    FRAME_PERIOD_S,
    ActionFilter,
    EmaActionFilter,
    HmmActionFilter,
)
from escort_robot.tracking.tracker import make_action_filter
from escort_robot.types import Action

DT = FRAME_PERIOD_S
# Mean delay on clean noisy streams measured for the default filters (docs/tracking.md:
# 0.51-0.54 s HMM, 0.40-0.44 s EMA), rounded up; the noise-free ramp must not be slower.
MEASURED_DELAY_S = 0.6


def default_filters() -> list[ActionFilter]:
    cfg = TrackingConfig()
    return [
        make_action_filter(cfg),
        make_action_filter(cfg.model_copy(update={"action_filter": "ema"})),
    ]


def all_filters() -> list[ActionFilter]:
    return [
        *default_filters(),
        HmmActionFilter(0.9, 0.0, evidence_exponent=1.0),
        EmaActionFilter(1.0, 0.0),
    ]


def assert_distribution(p: tuple[float, float, float]) -> None:
    assert len(p) == 3
    assert all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in p), p
    assert abs(sum(p) - 1.0) <= 1e-9, p


@pytest.mark.parametrize("filt", all_filters(), ids=lambda f: type(f).__name__)
def test_output_is_always_a_distribution_whatever_the_input(filt: ActionFilter) -> None:
    rng = np.random.default_rng(7)
    garbage: list[object] = [
        (math.nan, 0.5, 0.5),
        (math.inf, 0.0, 0.0),
        (-0.5, 1.0, 0.5),
        (0.0, 0.0, 0.0),
        (1e300, 1e300, 1e300),
        (2.0, 0.0, 0.0),
        (0.5, 0.5),
        (1e-300, 0.0, 0.0),
        "abc",
    ]
    for _ in range(3000):
        r = rng.random()
        if r < 0.5:
            probs: object = tuple(rng.dirichlet(np.full(3, rng.uniform(0.05, 5.0))))
        elif r < 0.6:
            probs = None
        elif r < 0.8:
            probs = garbage[int(rng.integers(len(garbage)))]
        else:
            probs = tuple(rng.normal(0.3, 1.0, 3))
        dt = float(rng.choice([DT, 0.0, -DT, math.nan, 1e6, rng.exponential(DT)]))
        out = filt.update(probs, dt)  # type: ignore[arg-type]
        assert_distribution(out)
        assert_distribution(filt.probs)
        assert isinstance(filt.action, Action)
    assert filt.rejected_inputs > 0 and filt.renormalised_inputs > 0 and filt.bad_dt_inputs > 0


@pytest.mark.parametrize("filt", default_filters(), ids=lambda f: type(f).__name__)
@pytest.mark.parametrize("confidence", [0.6, 0.7, 0.8, 0.9, 1.0])
@pytest.mark.parametrize("wrong", [Action.LAGGING, Action.STOPPING])
def test_a_single_wrong_frame_never_flips_the_action(
    filt: ActionFilter, confidence: float, wrong: Action
) -> None:
    for split in (0.0, 0.5, 1.0):  # how the remaining mass sits on the other two classes
        rest = 1.0 - confidence
        steady = (confidence, rest * split, rest * (1.0 - split))
        filt.reset()
        for _ in range(90):
            filt.update(steady, DT)
        assert filt.action == Action.FOLLOWING
        for bad_p in (0.9, 1.0):  # confidently wrong, and certain
            bad = [(1.0 - bad_p) / 2.0] * 3
            bad[wrong] = bad_p
            filt.update((bad[0], bad[1], bad[2]), DT)
            assert filt.action == Action.FOLLOWING
            for _ in range(30):  # and its after-effect does not flip it either
                filt.update(steady, DT)
                assert filt.action == Action.FOLLOWING


@pytest.mark.parametrize("filt", default_filters(), ids=lambda f: type(f).__name__)
def test_a_sustained_change_flips_within_the_measured_delay(filt: ActionFilter) -> None:
    model = study.ClassifierModel(noise_sigma=0.0)  # the ramp alone, no noise
    rng = np.random.default_rng(3)
    stream = study.make_stream("clean", rng, model)
    score = study.run_filter(filt, stream)
    assert score.missed == 0 and score.spurious == 0
    assert len(score.delays_s) == len(stream.changes) == 3
    assert max(score.delays_s) <= MEASURED_DELAY_S


def test_hysteresis_holds_the_action_until_the_lead_is_large_enough() -> None:
    filt = EmaActionFilter(alpha=1.0, hysteresis=0.2)  # alpha 1: output = input
    filt.update((0.6, 0.3, 0.1), DT)
    assert filt.action == Action.FOLLOWING
    filt.update((0.4, 0.5, 0.1), DT)  # lagging leads by 0.1 < 0.2
    assert filt.action == Action.FOLLOWING
    filt.update((0.35, 0.55, 0.1), DT)  # leads by 0.2
    assert filt.action == Action.LAGGING


def test_hmm_prediction_composes_over_any_dt() -> None:
    a, b = HmmActionFilter(0.97, 0.15), HmmActionFilter(0.97, 0.15)
    for f in (a, b):
        f.update((0.9, 0.05, 0.05), DT)
    a.update(None, DT)
    a.update(None, 2.5 * DT)
    b.update(None, 3.5 * DT)
    np.testing.assert_allclose(a.probs, b.probs, rtol=1e-12)


def test_hmm_forgets_towards_uniform_without_output_but_keeps_the_action() -> None:
    filt = HmmActionFilter(0.97, 0.15)
    for _ in range(60):
        filt.update((0.1, 0.1, 0.8), DT)
    assert filt.action == Action.STOPPING
    before = filt.probs[Action.STOPPING]
    filt.update(None, 2.0)
    after = filt.probs[Action.STOPPING]
    assert 1.0 / 3.0 < after < before
    assert filt.action == Action.STOPPING


def test_ema_holds_through_gaps() -> None:
    filt = EmaActionFilter(0.2, 0.15)
    filt.update((0.2, 0.7, 0.1), DT)
    held = filt.probs
    filt.update(None, 5.0)
    assert filt.probs == pytest.approx(held, abs=1e-12)


def test_invalid_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="stay_probability"):
        HmmActionFilter(1.0, 0.1)
    with pytest.raises(ValueError, match="hysteresis"):
        EmaActionFilter(0.2, 1.5)
    with pytest.raises(ValueError, match="alpha"):
        EmaActionFilter(0.0, 0.1)


def test_study_runs_end_to_end_and_scores_sensibly(tmp_path: object) -> None:
    raw = study.Candidate("raw", lambda: EmaActionFilter(1.0, 0.0))
    hmm = study.Candidate("hmm", lambda: make_action_filter(TrackingConfig()))
    rows, accuracy = study.study(n_streams=2, seed=1, chosen=[raw, hmm])
    assert {r.scenario for r in rows} == set(study.SCENARIOS)
    assert all(0.5 < a < 1.0 for a in accuracy.values())
    spurious = {name: sum(r.spurious for r in rows if r.name == name) for name in ("raw", "hmm")}
    assert spurious["hmm"] < spurious["raw"] / 5  # smoothing is the point
    table = study.format_table(study.summarise(rows))
    assert table.count("\n") == 3  # header, rule, two filters
