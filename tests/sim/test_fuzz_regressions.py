"""Escorts the fuzz found broken (config/scenarios/fuzz/): every invariant must hold.

Each file is a violating run written by `sim --fuzz` (same drawn escort, same seed).
A case the controller still fails is xfail (not strict) with what goes wrong; the
others must pass.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from escort_robot.config_load import config_dir
from escort_robot.sim.closed_loop import run_scenario
from escort_robot.sim.invariants import check
from escort_robot.sim.scenario import load_scenario

CASES = sorted((config_dir() / "scenarios" / "fuzz").glob("*.yaml"))
# file stem -> why it fails today (None: it must pass now)
EXPECTED_TO_FAIL: dict[str, str] = {}
# Fixed by the guide rules (lead off after a halt, a "not seen" halt ends on
# re-acquisition), now regression tests: 0031 (hospital, 2.4 m gap, stop-go for 250 s),
# 0032 (airport, brisk close walker out of view: the deadlock), 0130 (hospital,
# halted 28.7 s with the escortee waiting 1.5 m behind). 0014 (hospital, reaction
# 1.25 s: stop-go after every halt, then three "I can't see you" prompts with the
# escortee hidden 1.9 m behind) by leading off at a speed a follower is seen walking at,
# counting a stop's hold from the end of the start grace, and leading off blind for an
# escortee last measured within lead_off.blind_gap_m (behaviours/state_machine.py).
# 0128 (mall: a walker on the robot's line stood 0.58 m behind it, between it and the
# escortee, through every lead-off) by the crowd model: walkers pass someone in their
# lane, or hold back, rather than queue at the keep-clear distance (world/crowd.py).


def _param(path: Path) -> object:
    reason = EXPECTED_TO_FAIL.get(path.stem)
    marks = [pytest.mark.xfail(strict=False, reason=reason)] if reason else []
    return pytest.param(path, id=path.stem, marks=marks)


def test_the_regression_cases_are_drawn_fuzz_escorts() -> None:
    assert CASES, "config/scenarios/fuzz/ holds the fuzz's regression cases"
    for path in CASES:
        scenario, _ = load_scenario(path)
        assert scenario.escortee.behaviour is not None
        assert scenario.expect.invariants  # the file says what must hold
    assert set(EXPECTED_TO_FAIL) <= {p.stem for p in CASES}


@pytest.mark.slow
@pytest.mark.parametrize("path", [_param(p) for p in CASES])
def test_fuzz_regression_keeps_every_invariant(path: Path) -> None:
    scenario, _ = load_scenario(path)
    run = run_scenario(scenario)
    broken = [f"{v.name}: {v.detail} (at {v.at_s} s)" for v in check(run) if not v.ok]
    assert not broken, f"{path.name}: {'; '.join(broken)}"
