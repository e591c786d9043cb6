"""The evaluation harness's "as the robot runs" method is the robot's: the same
associator (tracking.associator, inside EscortPerception) fed the same predicted box
(tracking.SubjectTracker.predicted_box), so one sequence of frames gives the same
subject through the runtime's perception worker and through the harness."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import torch

from escort_robot.clock import FakeClock
from escort_robot.config import CameraMount, Config
from escort_robot.evaluation.harness import EvalConfig, Records, SequenceRun, TrackedBox, Truth
from escort_robot.evaluation.metrics import truth_index
from escort_robot.hardware import Frame
from escort_robot.perception.export import random_parts
from escort_robot.perception.pipeline import EscortPerception
from escort_robot.runtime.mailbox import Latest
from escort_robot.runtime.perception_worker import PerceptionWorker
from escort_robot.runtime.stack_factory import build_control_stack, mock_base
from escort_robot.types import BoxPx, Observation, Odometry, PersonDetection
from tests.perception.fixed_heads import FEATURES, STRIDE_PX, TINY, FixedPeople

torch.set_num_threads(1)

SCALE = 2.0  # the frames are 128x192, twice the 64x96 input
FPS = 30.0
FRAMES = 40


def _cells(k: int) -> list[tuple[int, int, float]]:
    """The escortee (tall, enrolled as the largest) walks right, towards the other
    person, who stands."""
    return [(4, 1 + k // 10, 3.0), (4, 9, 2.5)]


def _box(cell: tuple[int, int, float]) -> BoxPx:
    r, c, half = cell
    cx, cy, d = (c + 0.5) * STRIDE_PX, (r + 0.5) * STRIDE_PX, half * STRIDE_PX
    return BoxPx(*(SCALE * v for v in (cx - d, cy - d, cx + d, cy + d)))


def _image() -> np.ndarray:
    """Two colours side by side: people look like what they stand on."""
    image = np.zeros((128, 192, 3), dtype=np.uint8)
    image[:, :96] = (30, 30, 220)
    image[:, 96:] = (200, 80, 40)
    return image


def _config() -> Config:
    cfg = Config()
    camera = CameraMount(width_px=192, height_px=128)  # the frames' camera
    return cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"camera": camera})})


def _index(subject: PersonDetection | None, boxes: torch.Tensor) -> int | None:
    if subject is None:
        return None
    b = subject.box
    return truth_index(torch.tensor([b.x1_px, b.y1_px, b.x2_px, b.y2_px]), boxes)


def test_the_harness_and_the_robot_s_worker_choose_the_same_subject_on_the_same_box() -> None:
    cfg = _config()
    head = FixedPeople()
    parts = random_parts(TINY, features=FEATURES, window=8, seed=0)
    parts.dense_head = head
    image = _image()

    # The robot: the control stack on a fake clock, standing (nobody pressed Start, so
    # the base stays at the origin), the runtime's perception worker stepped per frame
    # as the simulator steps it; the stack ticks at each frame's stamp.
    clock = FakeClock()
    stack = build_control_stack(cfg, mock_base(cfg, clock, connect=True), clock)
    robot = EscortPerception(parts)
    worker = PerceptionWorker(stack, robot, Latest(), start="operator", halt=threading.Event())
    worker.arm()

    # The harness's gated method on the same frames, with the robot's tracker.
    paper, gated = EscortPerception(parts), EscortPerception(parts)
    run = SequenceRun(
        paper, gated, None, 96.0, FPS, EvalConfig(), lambda: 0.0, TrackedBox(cfg.robot.camera, cfg)
    )
    rec = Records()

    robot_chosen, harness_chosen, predicted = [], [], []
    for k in range(FRAMES):
        stamp = k / FPS
        clock.sleep_until(stamp)
        head.cells = _cells(k)
        boxes = torch.tensor([[b.x1_px, b.y1_px, b.x2_px, b.y2_px] for b in map(_box, head.cells)])
        stack.tick()
        job = worker.prepare(Frame(image, stamp, k, "test"))
        obs: Observation = worker.complete(job)
        robot_chosen.append(_index(obs.subject, boxes))

        found = paper.detect(image, scheduled=True).above(paper.person_score)
        if k == 0:
            assert run.enrol(found.above(paper.enrol_min_score), _box(head.cells[0]))
        pose = Odometry(stamp, 0.0, 0.0, 0.0, 0.0, 0.0)  # the robot's, standing
        harness_box = run.tracked.predict(stamp, pose)
        truth = Truth(boxes, torch.ones(2), 0, 1.0, 0, 0.0, stamp, pose)
        run.step(found, truth, k, scored=False, rec=rec)
        harness_chosen.append(rec.reid["escorte_gated"][-1].chosen)
        predicted.append((job.predicted_box, harness_box))

    assert stack.reference_captured
    # The same predicted box, frame by frame, from the tracker through the camera model.
    for robot_box, harness_box in predicted:
        assert (robot_box is None) == (harness_box is None)
        if robot_box is not None and harness_box is not None:
            assert robot_box.x1_px == pytest.approx(harness_box.x1_px, abs=1e-9)
            assert robot_box.y2_px == pytest.approx(harness_box.y2_px, abs=1e-9)
    # The gated rule ran on most frames; the one-cell jumps (16 px at once) also drop the
    # track for a few frames, and both re-acquire alike.
    assert sum(r is not None for r, _ in predicted) >= FRAMES // 2
    # ... and the same subject: the escortee, followed as they walk past the other person.
    assert robot_chosen == harness_chosen
    assert robot_chosen == [0] * FRAMES
