"""`sim --perception network`: the EscortE pipeline drives the closed loop."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from escort_robot.cli import main
from escort_robot.perception import YolosSpec
from escort_robot.perception.export import random_parts, write_model_dir
from escort_robot.sim.closed_loop import run_scenario
from escort_robot.sim.network_perception import NetworkFramePerception
from escort_robot.sim.scenario import load_scenario
from escort_robot.types import MOVING_MODES


def test_network_perception_runs_the_loop_and_never_escorts_nobody(
    untrained_model: Path, short_escort: Path
) -> None:
    scenario, _ = load_scenario(short_escort)
    run = run_scenario(scenario, perception=NetworkFramePerception.load(untrained_model))
    assert len(run.frames) >= 100 and all(f.observation.latency_s > 0 for f in run.frames)
    # Random weights find nobody reliably; whatever they report, the robot only moves
    # while the tracker has recently seen a subject.
    cfg = run.cfg
    allowed_s = cfg.escort.unseen_grace_s + cfg.control.max_perception_age_s + 0.1
    for r in run.ticks:
        if abs(r.command.twist.linear_mps) > 0.05 and r.decision.mode in MOVING_MODES:
            assert r.estimate is not None and r.estimate.measurement_age_s <= allowed_s


def test_sim_command_with_the_network(
    untrained_model: Path, short_escort: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    argv = ["sim", "--scenario", str(short_escort), "--perception", "network"]
    assert main([*argv, "--model", str(untrained_model), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] >= 100 and summary["observations"] > 0


def test_network_perception_needs_a_model(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import escort_robot.shipped

    # An installation without the shipped model: --model is needed.
    monkeypatch.setattr(escort_robot.shipped, "SHIPPED_MODEL_DIR", tmp_path / "none")
    assert main(["sim", "--scenario", "follow_to_goal", "--perception", "network"]) == 2
    assert "needs --model DIR" in capsys.readouterr().err
    assert (
        main(
            [
                "sim",
                "--scenario",
                "follow_to_goal",
                "--perception",
                "network",
                "--model",
                str(tmp_path / "nope"),
            ]
        )
        == 2
    )


def test_bench_runtime_runs_a_model_folder_end_to_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = YolosSpec(
        hidden_size=32, num_layers=1, num_heads=2, mlp_size=64, image_size_hw=(96, 160)
    )
    untrained_model = tmp_path / "model"
    write_model_dir(untrained_model, random_parts(spec, window=60))  # the configured w
    out = tmp_path / "bench.json"
    args = ["bench", "runtime", "--camera", "mock://?fps=30&width=320&height=192"]
    args += ["--seconds", "2", "--model", str(untrained_model), "--threads", "1"]
    assert main([*args, "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["perception"].startswith(f"EscortE {untrained_model} (torch")
    assert result["frames_processed_per_s"] > 2.0
    assert result["faults"] == []
    assert result["perception_stages"] == (2 if len(os.sched_getaffinity(0)) >= 2 else 1)
    goals = result["goals"]  # a model is judged by issue 7's goals, not the stand-in's
    assert (goals["frames_per_s"], goals["latency_p99_ms"]) == (30.0, 66.0)
    span_s = result["frames_perceived_span_s"]  # every frame of a 30 fps camera, or more
    assert goals["frames_per_s_met"] == (result["frames_processed_per_s"] >= 30.0 - 0.5 / span_s)
    # A corrupt model folder is a usage error naming the file, not a traceback.
    bad = tmp_path / "bad"
    bad.mkdir()
    for f in untrained_model.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    (bad / "backbone.safetensors").write_bytes(b"garbage")
    capsys.readouterr()
    assert main([*args[:-4], "--model", str(bad), "--seconds", "1"]) == 2
    assert "backbone.safetensors" in capsys.readouterr().err
    assert main([*args[:-4], "--threads", "1"]) == 2  # --threads without --model


def test_scoring_attributes_a_box_to_the_person_whose_body_it_lies_on() -> None:
    from escort_robot.sim.network_perception import label_identity
    from escort_robot.types import Action, BoxPx
    from escort_robot.world.labels import FrameLabels, PersonLabel

    near = PersonLabel(1, BoxPx(140, 0, 230, 180), 0.6, 1.3, True)  # head and feet cut
    far = PersonLabel(2, BoxPx(40, 60, 70, 140), 1.0, 6.0, False)
    labels = FrameLabels(0.0, Action.FOLLOWING, 1.3, near, (near, far))
    assert label_identity(BoxPx(142, 2, 228, 178), labels) == 1  # the whole escortee
    assert label_identity(BoxPx(41, 62, 69, 139), labels) == 2
    # The torso of the escortee, boxed alone: IoU 0.2 with their box, but on their body.
    assert label_identity(BoxPx(180, 40, 215, 125), labels) == 1
    # A box on nobody, and one straddling both people, belong to no one.
    assert label_identity(BoxPx(260, 20, 300, 120), labels) is None
    assert label_identity(BoxPx(60, 40, 160, 160), labels) is None


def test_scoring_by_pixels_gives_the_escortee_a_box_on_them_not_whoever_hides_behind() -> None:
    import numpy as np

    from escort_robot.sim.network_perception import label_identity
    from escort_robot.types import Action, BoxPx
    from escort_robot.world.labels import FrameLabels, PersonLabel

    owners = np.zeros((180, 320), np.uint16)
    owners[:, 130:230] = 1  # the escortee, near: the whole image height, a bag on the left
    owners[:, 165:168] = 2  # someone right behind them, seen only as two slivers
    owners[:, 195:198] = 2
    owners[60:140, 260:290] = 3  # a passer-by, apart
    near = PersonLabel(1, BoxPx(130, 0, 230, 180), 0.6, 1.3, True)
    behind = PersonLabel(2, BoxPx(165, 0, 198, 180), 0.1, 1.4, False)
    apart = PersonLabel(3, BoxPx(260, 60, 290, 140), 1.0, 5.0, False)
    people = (near, behind, apart)
    by_pixels = FrameLabels(0.0, Action.FOLLOWING, 1.3, near, people, owners=owners)
    by_boxes = FrameLabels(0.0, Action.FOLLOWING, 1.3, near, people)
    on_body = BoxPx(160, 10, 205, 170)  # the detector's box of the escortee's torso
    assert label_identity(on_body, by_boxes) == 2  # the box rule is fooled by the slivers
    assert label_identity(on_body, by_pixels) == 1
    assert label_identity(BoxPx(258, 58, 292, 142), by_pixels) == 3
    assert label_identity(BoxPx(0, 0, 100, 100), by_pixels) is None  # on nobody
    assert label_identity(BoxPx(206, 50, 290, 150), by_pixels) is None  # across two people
    assert label_identity(BoxPx(196, 50, 290, 150), by_pixels) == 1  # mostly the escortee
    assert by_pixels == by_boxes  # the owner map is not part of the labels' value


def test_scoring_settles_a_box_across_two_overlapping_people_by_their_figures() -> None:
    """A crosser passes right in front of the escortee: a box around the escortee's whole
    figure holds both people's pixels, neither dominating. It is the escortee's when
    they show the most pixels there and the box fits their unoccluded figure best; when
    pixels and figure disagree, or without figures, it is nobody's."""
    import numpy as np

    from escort_robot.sim.network_perception import label_identity
    from escort_robot.types import Action, BoxPx
    from escort_robot.world.labels import FrameLabels, PersonLabel

    def scene(crosser_right_px: int, figures: bool = True) -> FrameLabels:
        owners = np.zeros((180, 320), np.uint16)
        # owners: k + 1 for people[k], nearest first (the crosser, then the escortee)
        owners[10:180, 120:200] = 2  # the escortee's figure
        owners[:, 100:crosser_right_px] = 1  # the crosser, nearer, in front of them
        escortee_full = BoxPx(120, 10, 200, 180) if figures else None
        crosser_full = BoxPx(100, 0, crosser_right_px, 180) if figures else None
        escortee = PersonLabel(
            1, BoxPx(crosser_right_px, 10, 200, 180), 0.5, 1.5, True, escortee_full
        )
        crosser = PersonLabel(
            2, BoxPx(100, 0, crosser_right_px, 180), 1.0, 1.2, False, crosser_full
        )
        return FrameLabels(0.0, Action.FOLLOWING, 1.5, escortee, (crosser, escortee), owners=owners)

    around_escortee = BoxPx(120, 10, 200, 180)
    # Escortee pixels 42 columns to the crosser's 38 (1.1 : 1, short of dominance): theirs.
    assert label_identity(around_escortee, scene(158)) == 1
    # The crosser's 42 to the escortee's 38: the most pixels and the best figure disagree.
    assert label_identity(around_escortee, scene(162)) is None
    # Without the figures the box stays nobody's, as before.
    assert label_identity(around_escortee, scene(158, figures=False)) is None
    # Clear dominance decides as it did: a box on the crosser is the crosser's.
    assert label_identity(BoxPx(100, 0, 150, 180), scene(158)) == 2
