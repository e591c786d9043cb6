"""EscortPerception on random weights: boxes, enrolment, the paper's rule, the gated rule."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.checkpoint import CheckpointError
from escort_robot.perception.dense_head import DenseOutput, DensePersonHead
from escort_robot.perception.export import (
    MODEL_FILE,
    ModelParts,
    random_parts,
    read_model_dir,
    write_model_dir,
)
from escort_robot.perception.pipeline import EscortPerception, PipelineConfig
from escort_robot.perception.yolos_spec import YolosSpec
from escort_robot.types import BoxPx
from tests.perception.fixed_heads import FEATURES, STRIDE_PX, TINY, FixedPeople

torch.set_num_threads(1)

WINDOW = 8


def _parts(head: DensePersonHead | None = None, seed: int = 0) -> ModelParts:
    parts = random_parts(TINY, features=FEATURES, window=WINDOW, seed=seed)
    if head is not None:
        parts.dense_head = head
    return parts


def _image(h: int = 128, w: int = 192, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def _two_people_image(h: int = 128, w: int = 192) -> np.ndarray:
    """Left half red, right half blue: two people that look different."""
    image = np.zeros((h, w, 3), dtype=np.uint8)
    image[:, : w // 2] = (30, 30, 220)
    image[:, w // 2 :] = (220, 60, 30)
    return image


# Person A at cell (4, 3) -> model box centre (28, 36) px; B at (4, 9) -> (76, 36) px.
A_CELL, B_CELL = (4, 3, 2.0), (4, 9, 2.0)
SCALE = 2.0  # the 128x192 test frames are twice the 64x96 model input


def _box_in_input(cell: tuple[int, int, float]) -> BoxPx:
    r, c, half = cell
    cx, cy = (c + 0.5) * STRIDE_PX, (r + 0.5) * STRIDE_PX
    d = half * STRIDE_PX
    return BoxPx(*(SCALE * v for v in (cx - d, cy - d, cx + d, cy + d)))


def test_boxes_come_back_in_the_input_frame_pixels() -> None:
    parts = _parts(FixedPeople([A_CELL]))
    fields = {f: getattr(parts, f) for f in ("backbone", "dense_head", "reid_head")}
    perception = EscortPerception.from_modules(
        **fields,
        reid_features=parts.reid_features,
        action_head=parts.action_head,
        action_features=parts.action_features,
    )
    obs = perception.process(_image(), stamp_s=1.0, frame_index=3)
    assert obs.stamp_s == 1.0 and obs.frame_index == 3
    assert len(obs.people) == 1
    want = _box_in_input(A_CELL)
    got = obs.people[0].box
    for a, b in zip(
        (got.x1_px, got.y1_px, got.x2_px, got.y2_px),
        (want.x1_px, want.y1_px, want.x2_px, want.y2_px),
        strict=True,
    ):
        assert a == pytest.approx(b, abs=1e-3)
    assert obs.people[0].score == pytest.approx(torch.sigmoid(torch.tensor(10.0)).item())
    assert obs.subject is None  # nobody enrolled yet
    assert obs.people[0].reid_distance is None


def test_random_network_gives_a_well_formed_observation_and_action_after_the_window() -> None:
    ticks = iter(range(10**6))
    perception = EscortPerception(
        _parts(),
        PipelineConfig(min_person_score=0.0, max_people=3),
        timer=lambda: 0.01 * next(ticks),
    )
    image = _image(seed=1)
    assert perception.enrol(image)
    probs = []
    for i in range(WINDOW):
        obs = perception.process(image, stamp_s=i / 30, frame_index=i)
        assert len(obs.people) == 3
        assert obs.subject is not None  # the same frame as the reference
        assert obs.subject.reid_distance == pytest.approx(0.0, abs=1e-4)
        assert obs.latency_s == pytest.approx(0.03)  # four timer reads per frame
        probs.append(obs.action_probs)
    first_full = WINDOW // 2 - 1  # ActionStream answers from half a window of seen frames
    assert all(p is None for p in probs[:first_full])
    assert all(p is not None for p in probs[first_full:])
    last = probs[-1]
    assert last is not None and sum(last) == pytest.approx(1.0) and min(last) >= 0.0


def test_threshold_zero_means_the_subject_is_always_absent() -> None:
    perception = EscortPerception(
        _parts(FixedPeople([A_CELL, B_CELL])), PipelineConfig(reid_threshold=0.0)
    )
    image = _two_people_image()
    assert perception.enrol(image)
    for i in range(WINDOW):
        obs = perception.process(image, i / 30, i)
        assert obs.subject is None
        assert obs.action_probs is None
        assert all(p.reid_distance is not None for p in obs.people)


def test_enrolment_takes_the_person_in_the_given_box() -> None:
    image = _two_people_image()
    perception = EscortPerception(_parts(FixedPeople([A_CELL, B_CELL])))
    assert perception.enrol(image, box=_box_in_input(B_CELL))
    obs = perception.process(image, 0.0, 0)
    assert obs.subject is not None
    assert obs.subject.box.centre_x_px == pytest.approx(_box_in_input(B_CELL).centre_x_px)
    assert obs.subject.reid_distance == pytest.approx(0.0, abs=1e-4)

    fresh = EscortPerception(_parts(FixedPeople([A_CELL, B_CELL])))
    assert not fresh.enrol(image, box=BoxPx(0.0, 120.0, 4.0, 128.0))  # overlaps nobody
    assert not fresh.enrolled


def test_without_a_box_enrolment_takes_the_largest_person() -> None:
    image = _two_people_image()
    big_b = (4, 8, 3.0)
    perception = EscortPerception(_parts(FixedPeople([A_CELL, big_b])))
    assert perception.enrol(image)
    obs = perception.process(image, 0.0, 0)
    assert obs.subject is not None
    assert obs.subject.box.centre_x_px == pytest.approx(_box_in_input(big_b).centre_x_px)


def test_gallery_never_absorbs_a_far_away_person() -> None:
    image = _two_people_image()
    probe = EscortPerception(_parts(FixedPeople([A_CELL, B_CELL])))
    assert probe.enrol(image, box=_box_in_input(A_CELL))
    b_distance = probe.process(image, 0.0, 0).people[1].reid_distance
    assert b_distance is not None and b_distance > 0.0
    config = PipelineConfig(
        reid_threshold=0.9 * b_distance,  # B never passes as the subject on appearance
        gallery_size=4,
        gallery_every_frames=1,
        motion_gate=1.0,
    )
    perception = EscortPerception(_parts(FixedPeople([A_CELL, B_CELL])), config)
    assert perception.enrol(image, box=_box_in_input(A_CELL))
    at_b, at_a = _box_in_input(B_CELL), _box_in_input(A_CELL)
    for i in range(6):
        # The tracker (wrongly) expects the subject where B is: A matches perfectly but
        # is far from the prediction, so it is gated out -- and never absorbed.
        obs = perception.process(image, i / 30, i, predicted_box=at_b)
        assert obs.subject is None
    assert len(perception.gallery) == 0
    for i in range(6, 12):
        obs = perception.process(image, i / 30, i, predicted_box=at_a)
        assert obs.subject is not None
        assert obs.subject.box.centre_x_px == pytest.approx(at_a.centre_x_px)
    assert len(perception.gallery) == 4  # confident, near the prediction: FIFO full
    assert perception.gallery.additions == 6


def test_while_tracking_someone_matching_far_worse_than_the_escortee_is_not_taken() -> None:
    """A look-alike steps in front of the escortee, right where the tracker expects them:
    under the ReID threshold, but far above how closely the escortee has been matching."""
    image = _two_people_image()
    probe = EscortPerception(_parts(FixedPeople([A_CELL, B_CELL])))
    assert probe.enrol(image, box=_box_in_input(A_CELL))
    b_distance = probe.process(image, 0.0, 0).people[1].reid_distance
    assert b_distance is not None and b_distance > 0.0
    at_a, at_b = _box_in_input(A_CELL), _box_in_input(B_CELL)

    def tracked(track_factor: float) -> list[float | None]:
        config = PipelineConfig(
            reid_threshold=1.5 * b_distance,  # B passes the threshold on appearance
            motion_gate=1.0,  # and the gate keeps A out when B's place is predicted
            track_factor=track_factor,
            track_history_frames=5,
            track_min_history=3,
            track_memory_frames=3,
            bystander_memory_frames=0,  # B stood beside A: the bystander rule alone refuses B
        )
        perception = EscortPerception(_parts(FixedPeople([A_CELL, B_CELL])), config)
        assert perception.enrol(image, box=at_a)
        centres: list[float | None] = []
        # A matched closely for 4 frames, then the tracker expects the subject where B
        # stands (frames 4-5), then loses the track (no prediction: frames 6-7; the
        # paper's rule over all of the frame without the gate would find A, so A is
        # kept out of these frames), then predicts B's place again.
        image_b = image.copy()
        image_b[:, : image.shape[1] // 2] = image[:, image.shape[1] // 2 :]  # A looks like B
        schedule = [(image, at_a)] * 4 + [(image, at_b)] * 2 + [(image_b, None)] * 2
        for i, (frame, predicted) in enumerate([*schedule, (image, at_b)]):
            obs = perception.process(frame, i / 30, i, predicted_box=predicted)
            centres.append(None if obs.subject is None else obs.subject.box.centre_x_px)
        return centres

    a, b = at_a.centre_x_px, at_b.centre_x_px
    # Off, B is taken at once, and without a prediction one of the B-like two. On, B is
    # refused while A's recent matches (at ~0) say how the escortee matches, with the
    # prediction and without it; 3 frames after A's last match that is forgotten, and
    # a B-like person is taken again under the plain threshold (first the left one).
    off = tracked(0.0)
    assert off[:6] == [a, a, a, a, b, b] and None not in off
    assert tracked(3.0) == [a, a, a, a, None, None, None, a, b]
    with pytest.raises(ValueError, match="track_min_history"):
        PipelineConfig(track_history_frames=5, track_min_history=6)
    with pytest.raises(ValueError, match="track_floor"):
        PipelineConfig(track_floor=1.5)
    with pytest.raises(ValueError, match="track_memory_frames"):
        PipelineConfig(track_memory_frames=0)


def test_without_a_prediction_or_with_the_gate_off_the_paper_rule_is_used() -> None:
    image = _two_people_image()
    at_b = _box_in_input(B_CELL)
    for config in (PipelineConfig(use_motion_gate=False), PipelineConfig()):
        perception = EscortPerception(_parts(FixedPeople([A_CELL, B_CELL])), config)
        assert perception.enrol(image, box=_box_in_input(A_CELL))
        predicted = at_b if not config.use_motion_gate else None
        obs = perception.process(image, 0.0, 0, predicted_box=predicted)
        assert obs.subject is not None
        assert obs.subject.box.centre_x_px == pytest.approx(_box_in_input(A_CELL).centre_x_px)
        assert len(perception.gallery) == 0


def test_reset_forgets_the_reference_and_the_window() -> None:
    perception = EscortPerception(_parts(), PipelineConfig(min_person_score=0.0, max_people=2))
    image = _image(seed=2)
    assert perception.enrol(image)
    for i in range(WINDOW):
        perception.process(image, i / 30, i)
    perception.reset()
    assert not perception.enrolled
    obs = perception.process(image, 1.0, 30)
    assert obs.subject is None and obs.action_probs is None
    assert perception.stream.frames_pushed == 0


def test_detection_token_path_runs_with_published_style_weights() -> None:
    spec = YolosSpec(
        hidden_size=32,
        num_layers=1,
        num_heads=2,
        mlp_size=64,
        image_size_hw=(64, 96),
        num_detection_tokens=5,
        num_labels=2,
        person_class_index=1,
    )
    parts = random_parts(spec, dense=False, window=WINDOW)
    perception = EscortPerception(parts, PipelineConfig(min_person_score=0.0))
    image = _image(seed=3)
    enrolled = perception.enrol(image)
    obs = perception.process(image, 0.0, 0)
    assert len(obs.people) <= 5
    assert enrolled == (len(obs.people) > 0)
    for p in obs.people:
        assert 0.0 <= p.box.x1_px <= p.box.x2_px <= 192.0 + 1e-3


def test_bad_images_are_refused_with_a_clear_message() -> None:
    perception = EscortPerception(_parts())
    with pytest.raises(ValueError, match="BGR image"):
        perception.process(np.zeros((10, 10), dtype=np.uint8), 0.0, 0)
    with pytest.raises(ValueError, match="uint8"):
        perception.process(np.zeros((10, 10, 3), dtype=np.float32), 0.0, 0)


def test_model_folder_round_trip_gives_the_same_observations(tmp_path: object) -> None:
    from pathlib import Path

    root = Path(str(tmp_path)) / "model"
    parts = _parts(seed=4)
    write_model_dir(root, parts)
    config = PipelineConfig(min_person_score=0.0, max_people=3)
    a = EscortPerception(parts, config)
    b = EscortPerception.load(root, config)
    image = _image(seed=5)
    assert a.enrol(image) and b.enrol(image)
    for i in range(3):
        oa, ob = a.process(image, 0.0, i), b.process(image, 0.0, i)
        assert [p.box for p in oa.people] == [p.box for p in ob.people]
        assert oa.subject == ob.subject
    meta = root / MODEL_FILE
    meta.write_text(meta.read_text().replace("escort-robot-model", "something-else"))
    with pytest.raises(CheckpointError, match=r"model\.json"):
        read_model_dir(root)


def test_onnx_backend_without_exported_files_says_what_to_run() -> None:
    with pytest.raises(ValueError, match="escort-robot export"):
        EscortPerception(_parts(), PipelineConfig(backend="onnx"))


def test_configuration_is_taken_from_the_perception_section_and_checked() -> None:
    from escort_robot.config import PerceptionConfig

    config = PipelineConfig.from_config(PerceptionConfig(gallery_size=3, window_frames=WINDOW))
    # No venue threshold: the model's calibrated one applies.
    assert config.gallery_size == 3 and config.reid_threshold is None
    venue = PipelineConfig.from_config(PerceptionConfig(reid_threshold=1.2, window_frames=WINDOW))
    assert EscortPerception(_parts(), venue).threshold == 1.2
    assert EscortPerception(_parts(), config).gallery.size == 3
    with pytest.raises(ValueError, match="windows of 8 frames"):
        EscortPerception(_parts(), PipelineConfig.from_config(PerceptionConfig()))
    with pytest.raises(ValueError, match="backend"):
        PipelineConfig(backend="tensorrt")
    # A venue can switch the track threshold off; a negative factor is refused at load.
    off = PipelineConfig.from_config(PerceptionConfig(track_reid_factor=0.0))
    assert off.track_factor == 0.0
    assert PipelineConfig.from_config(PerceptionConfig()).track_factor > 0.0
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="track_reid_factor"):
        PerceptionConfig(track_reid_factor=-1.0)


def test_bench_pipeline_runs_reid_and_actions_on_four_people() -> None:
    from escort_robot.perception.bench import PEOPLE, bench_pipeline

    result = bench_pipeline(_parts(), "torch", "fp32", threads=1, frames=3)
    assert result["people"] == PEOPLE
    assert result["per_window_action"] is not None and result["per_window_action"]["n"] == 3
    assert result["per_frame_total"]["p50_ms"] >= result["per_frame_reid"]["p50_ms"]
    assert result["real_detector"] is None  # none fetched here: said so, not implied
    json.dumps(result, allow_nan=False)


def test_two_stage_pipeline_crops_every_person_and_reports_each_stage() -> None:
    from escort_robot.perception.two_stage import ResNet50Reid, TwoStagePipeline

    small = ResNet50Reid(layers=(1, 1, 1, 1)).eval()
    with torch.no_grad():
        assert small(torch.rand(2, 3, 64, 32)).shape == (2, 2048)
    parts = _parts()
    assert parts.dense_head is not None
    pipeline = TwoStagePipeline(parts.backbone, parts.dense_head, parts.input_hw())
    pipeline.reid = small  # the full ResNet-50 is for the benchmark, not a unit test
    boxes = torch.tensor([[0.1, 0.1, 0.3, 0.9], [0.5, 0.2, 0.7, 0.9]])
    times = pipeline.step(_image(), boxes)
    assert set(times) == {"detector_s", "reid_cnn_s", "gru_s", "total_s"}
    assert pipeline.gru.state is not None and pipeline.gru.state.shape[0] == 2  # one per track


def test_an_action_head_on_ego_speed_needs_the_robot_speed_and_gets_it() -> None:
    # geometry + the robot's own speed: what tells "stopped" from "lagging" while moving.
    ego = PersonFeatureSpec(use_tokens=False, use_colour=False, use_geometry=True, use_ego=True)
    parts = random_parts(TINY, features=FEATURES, window=WINDOW, action_features=ego)
    parts.dense_head = FixedPeople([A_CELL])
    perception = EscortPerception(parts, PipelineConfig(min_person_score=0.0))
    assert perception.needs_ego_speed
    image = _image(seed=4)
    assert perception.enrol(image)
    with pytest.raises(ValueError, match="ego_speed_mps"):
        perception.process(image, 0.0, 0)
    found = perception.detect(image)
    for speed in (0.0, 0.7, 1.3):
        vector = perception.action_vector(found, 0, ego_speed_mps=speed)
        assert vector.shape == (5,) and vector[-1].item() == pytest.approx(speed)
    probs = None
    for i in range(WINDOW):
        probs = perception.process(image, i / 30, i, ego_speed_mps=1.0).action_probs
    assert probs is not None and sum(probs) == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(ValueError, match="finite"):
        perception.action_vector(found, 0, ego_speed_mps=float("nan"))


def test_ego_speed_is_refused_as_an_identity_feature() -> None:
    ego = PersonFeatureSpec(use_tokens=False, use_colour=False, use_geometry=True, use_ego=True)
    with pytest.raises(ValueError, match="ReID features cannot use ego"):
        random_parts(TINY, features=ego, window=WINDOW)


def test_the_thread_setting_also_holds_opencv_to_it() -> None:
    import cv2

    before_cv, before_torch = cv2.getNumThreads(), torch.get_num_threads()
    try:
        EscortPerception(_parts(), PipelineConfig(threads=1))
        assert cv2.getNumThreads() == 1 and torch.get_num_threads() == 1
    finally:
        cv2.setNumThreads(before_cv)
        torch.set_num_threads(before_torch)


class FaintSecondPerson(FixedPeople):
    """A and B, B at heat 0.35: a person or not, depending on the person score."""

    def forward(self, patch_tokens: torch.Tensor, fine: torch.Tensor | None = None) -> DenseOutput:
        out = super().forward(patch_tokens, fine)
        r, c, _ = self.cells[1]
        out.heat_logits[:, 0, r, c] = float(torch.logit(torch.tensor(0.35)))
        return out


def test_people_count_from_the_models_person_score_unless_the_config_sets_one() -> None:
    head = FaintSecondPerson([A_CELL, B_CELL])
    assert len(EscortPerception(_parts(head)).process(_image(), 0.0, 0).people) == 2  # 0.3
    head.spec = replace(head.spec, person_score=0.4)  # a model calibrated to 0.4
    perception = EscortPerception(_parts(head))
    assert perception.person_score == 0.4 and perception.config.min_person_score == 0.4
    assert len(perception.process(_image(), 0.0, 0).people) == 1
    venue = EscortPerception(_parts(head), PipelineConfig(min_person_score=0.3))
    assert len(venue.process(_image(), 0.0, 0).people) == 2
    with pytest.raises(ValueError, match="min_person_score"):
        PipelineConfig(min_person_score=1.0)
