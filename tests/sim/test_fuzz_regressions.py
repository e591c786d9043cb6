"""Escorts the fuzz found broken (config/scenarios/fuzz/): every invariant must hold.

Each file is a violating run written by `sim --fuzz` (same drawn escort, same seed).
Those that need the guide rules of issue 29 item 3 (lead off slowly after a halt when
the escortee is close; a "not seen" halt resumes on re-acquisition; bounded
re-acquisition) are expected to fail until those rules land: xfail, not strict, so the
lead sees them pass and removes the mark.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from escort_robot.config_load import config_dir
from escort_robot.sim.closed_loop import run_scenario
from escort_robot.sim.invariants import check
from escort_robot.sim.scenario import load_scenario

CASES = sorted((config_dir() / "scenarios" / "fuzz").glob("*.yaml"))
GUIDE_RULES = "needs issue 29 item 3 (the guide rules on the other branch)"
# file stem -> why it fails today (None: it must pass now)
EXPECTED_TO_FAIL: dict[str, str] = {
    # Hospital, no episodes, reaction 1.25 s: the robot sets off from a halt, the
    # escortee (standing behind it) takes their reaction time to walk, the robot reads
    # "stopped" and halts again; three prompts with them waiting 1.8 m behind (10.8 s >
    # the 10 s interval), then stop-go every 1.5 s to the goal.
    "fuzz_s1_0014": f"{GUIDE_RULES}: lead off slowly after a halt when the escortee is close",
    # Airport, a brisk close walker (0.82 m, 1.19 m/s): out of view at close range, the
    # robot halts "not seen" and stays halted 8 s after they are back in view; then
    # stop-go ("escortee stopped" a second after each resume) and, with them standing
    # 1.07 m behind in view, "no response after 3 prompts": the deadlock.
    "fuzz_s1_0032": f"{GUIDE_RULES}: a 'not seen' halt resumes on re-acquisition; lead off",
    # Hospital, an escortee who keeps 2.4 m (past the 1.8 m follow gap: slowing all the
    # way) and reacts in 0.84 s: after every resume the robot creeps off, they take their
    # reaction time, it reads "stopped" and halts again, ~1.3 s apart, for 250 s: the
    # escort times out with them in view, willing, 2.3 m behind.
    "fuzz_s1_0031": f"{GUIDE_RULES}: lead off slowly and watch whether they follow",
    # Hospital, no episodes, 1.68 m gap: halted 28.7 s with the escortee waiting in view
    # 1.5 m behind (the 28 s in a hospital corridor), then terminated.
    "fuzz_s1_0130": f"{GUIDE_RULES}: lead off slowly after a halt when the escortee is close",
}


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
