"""Every shipped scenario meets its expectations in closed loop with oracle perception."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from escort_robot.cli import main
from escort_robot.config_load import ConfigError
from escort_robot.sim.closed_loop import run_scenario
from escort_robot.sim.scenario import load_scenario, shipped_scenarios
from escort_robot.sim.sim_report import sim_summary

SCENARIOS = shipped_scenarios()
REQUIRED = {
    "follow_to_goal",
    "lag_and_recover",
    "stop_prompt_resume",
    "stop_never_resume",
    "crowd_occlusion",
    "lookalike_crossing",
    "step_out_and_back",
}


def test_the_required_scenarios_are_shipped() -> None:
    assert {p.stem for p in SCENARIOS} >= REQUIRED


@pytest.mark.slow
@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_scenario_meets_its_expectations_with_the_oracle(path: Path) -> None:
    scenario, _ = load_scenario(path)
    run = run_scenario(scenario)
    summary = sim_summary(run)
    assert summary["expectations_met"], summary["failed_expectations"]
    assert summary["outcome"] == scenario.expect.outcome
    # What the closed-loop tests of the control stack also promise, in the rendered world.
    lim = run.cfg.effective_limits()
    assert summary["max_abs_accel_mps2"] <= lim.emergency.linear.acceleration * 1.01
    assert summary["max_abs_jerk_mps3"] <= lim.emergency.linear.jerk * 1.01


def test_sim_command_writes_outputs_and_check_fails_on_unmet_expectation(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (Path(SCENARIOS[0]).parent / "follow_to_goal.yaml").read_text()
    # Same escort, but expecting a termination that cannot happen.
    bad = tmp_path / "expect_wrong.yaml"
    bad.write_text(
        text.replace("outcome: arrived", "outcome: terminated").replace(
            "route_length_m: 40", "route_length_m: 12"
        )
    )
    out = tmp_path / "out"
    assert main(["sim", "--scenario", str(bad), "--out", str(out), "--check"]) == 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["outcome"] == "arrived" and not summary["expectations_met"]
    assert summary["failed_expectations"][0]["name"] == "outcome"
    lines = (out / "commands.csv").read_text().splitlines()
    assert lines[0] == "t_s,linear_mps,angular_radps,mode"
    assert len(lines) - 1 == summary["ticks"]
    # How far the gap the robot acted on was from the true one, while it saw the escortee.
    err = summary["gap_error_m"]
    assert 0 < err["ticks"] <= summary["ticks"] and abs(err["median"]) < 0.15
    assert (out / "timeline.png").stat().st_size > 10_000
    assert "expectations NOT met" in capsys.readouterr().out


def test_bad_scenario_file_names_file_and_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("escortee:\n  script:\n    - {kind: moonwalk, duration_s: 3}\n")
    with pytest.raises(ConfigError) as info:
        load_scenario(bad)
    issue = info.value.issues[0]
    assert issue.file == str(bad) and issue.key == "escortee.script.0.kind"
    assert main(["sim", "--scenario", str(bad)]) == 2
