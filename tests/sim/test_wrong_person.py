"""Wrong-person episodes: when a simulated escort took someone else, whose box, how."""

from __future__ import annotations

import itertools
import json
from dataclasses import replace
from pathlib import Path

import pytest

from escort_robot.cli import main
from escort_robot.sim.closed_loop import FINAL_MODES, run_scenario
from escort_robot.sim.scenario import load_scenario, shipped_scenarios
from escort_robot.sim.sim_report import sim_summary
from escort_robot.sim.wrong_person import (
    WrongObservation,
    by_kind,
    describe,
    episodes,
    wrong_observations,
)
from escort_robot.world.identity import lookalike_identity

LOOKALIKE = lookalike_identity(910006, 0)


def seen(stamp_s: float, identity: int | None, range_m: float | None = 1.2) -> WrongObservation:
    return WrongObservation(
        stamp_s=stamp_s,
        identity=identity,
        person_range_m=range_m,
        escortee_visible=0.3 if stamp_s < 2 else 0.8,
        escortee_range_m=1.4,
        reid_distance=0.9,
    )


def test_observations_close_in_time_are_one_episode_and_a_pause_starts_another() -> None:
    obs = [seen(1.0, LOOKALIKE, 0.7), seen(1.4, None, None), seen(1.9, LOOKALIKE, 1.3)]
    obs.append(seen(2.5, 973284))  # 0.6 s after the last one: a second episode
    found = episodes(list(reversed(obs)))  # order of arrival does not matter
    assert [(e.start_s, e.end_s, len(e.observations)) for e in found] == [
        (1.0, 1.9, 3),
        (2.5, 2.5, 1),
    ]
    first, second = (e.to_json() for e in found)
    assert first["people"] == {f"look-alike {LOOKALIKE}": 2, "nobody's box": 1}
    assert list(first["people"]) == [f"look-alike {LOOKALIKE}", "nobody's box"]
    assert first["person_range_m"] == [0.7, 1.3]  # nobody's box has no range
    assert first["escortee_visible"] == [0.3, 0.3]
    assert first["kinds"] == {"look-alike": 2, "nobody's box": 1}
    assert second["people"] == {"passer-by 973284": 1}
    line = describe(first)
    assert line.startswith(f"1.00-1.90 s, 3 obs.: look-alike {LOOKALIKE} (2), nobody's box (1)")
    assert "at 0.70-1.30 m" in line and "30 % in view" in line
    assert describe(second).startswith("2.50 s, 1 obs.: passer-by 973284 at 1.20 m")
    assert episodes([]) == []
    # A sweep row counts observations by kind of box, kinds without any left out.
    assert by_kind([first, second]) == {"look-alike": 2, "passer-by": 1, "nobody's box": 1}
    assert by_kind([second]) == {"passer-by": 1} and by_kind([]) == {}


@pytest.mark.slow
def test_sim_lists_each_episode_of_an_injected_look_alike(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The look-alike scenario with twice its swaps of the subject for a look-alike in view:
    # the tracker's gate rejects most, and the ones it takes are what the summary lists.
    text = next(p for p in shipped_scenarios() if p.stem == "lookalike_crossing").read_text()
    assert "identity_confusion: 0.15" in text
    scenario = tmp_path / "confused.yaml"
    scenario.write_text(text.replace("identity_confusion: 0.15", "identity_confusion: 0.3"))
    out = tmp_path / "out"
    assert main(["sim", "--scenario", str(scenario), "--seed", "3", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    found = summary["wrong_person_episodes"]
    assert summary["identity_switches"] > 0
    assert sum(e["observations"] for e in found) == summary["identity_switches"]
    for e in found:
        assert e["start_s"] <= e["end_s"]
        # The oracle confuses the escortee only with look-alikes in view.
        assert all(p.startswith("look-alike ") for p in e["people"])
        assert sum(e["people"].values()) == e["observations"]
        assert e["kinds"] == {"look-alike": e["observations"]}
        assert 0.0 <= e["escortee_visible"][0] <= e["escortee_visible"][1] <= 1.0
        assert 0.0 < e["person_range_m"][0] <= e["person_range_m"][1]
        lo, hi = e["escortee_range_m"]
        assert summary["min_gap_m"] - 0.01 <= lo <= hi <= summary["max_gap_m"] + 0.01
    later = [b["start_s"] - a["end_s"] for a, b in itertools.pairwise(found)]
    assert all(gap > 0.5 for gap in later)
    printed = capsys.readouterr().out
    listed = [line for line in printed.splitlines() if line.startswith("  wrong person ")]
    assert len(listed) == min(len(found), 5)
    assert describe(found[0]) in listed[0]
    assert (out / "timeline.png").stat().st_size > 10_000


def test_only_observations_before_the_outcome_count(tmp_path: Path) -> None:
    # A short escort to its goal with the oracle; someone else's box is put in one
    # accepted observation before the arrival and in one after it, while the robot brakes.
    _, path = load_scenario("follow_to_goal")
    short = tmp_path / "short_goal.yaml"
    short.write_text(path.read_text().replace("route_length_m: 40", "route_length_m: 6"))
    run = run_scenario(load_scenario(str(short))[0], seed=1)
    assert run.outcome == "arrived"
    end = next(i for i, r in enumerate(run.ticks) if r.decision.mode in FINAL_MODES)
    taken = [i for i, r in enumerate(run.ticks) if r.accepted and r.observation is not None]
    before = max(i for i in taken if i < end)
    after = min(i for i in taken if i > end)
    assert wrong_observations(run) == []
    for i in (before, after):
        tick = run.ticks[i]
        assert tick.observation is not None and tick.observation.subject is not None
        stranger = replace(tick.observation.subject, identity=973284)
        run.ticks[i] = replace(tick, observation=replace(tick.observation, subject=stranger))
    found = wrong_observations(run)
    changed = run.ticks[before].observation
    assert changed is not None and [o.stamp_s for o in found] == [changed.stamp_s]
    assert found[0].identity == 973284
    assert sim_summary(run)["identity_switches"] == 1
