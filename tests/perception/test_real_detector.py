"""The real-image detector beside the dense head: reading its graph, fusing the boxes,
finding the fetched network (and refusing an altered one), the pipeline's modes."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import torch

from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.dense_head import DenseHeadSpec, DenseOutput, DensePersonHead
from escort_robot.perception.export import random_parts, read_model_dir, write_model_dir
from escort_robot.perception.pipeline import EscortPerception, PipelineConfig
from escort_robot.perception.real_detector import (
    OnnxPersonDetector,
    PrimaryVote,
    RealDetectorSpec,
    fuse_boxes,
)
from escort_robot.perception.supply import SOURCE_FILE, SupplyError, fetched_path
from escort_robot.perception.yolos_spec import YolosSpec
from escort_robot.types import BoxPx

torch.set_num_threads(1)

TINY = YolosSpec(hidden_size=32, num_layers=1, num_heads=2, mlp_size=64, image_size_hw=(64, 96))
FEATURES = PersonFeatureSpec(colour_bins=2, colour_samples_hw=(8, 4), token_samples_hw=(4, 2))
# Two people for the fake detector (y1, x1, y2, x2 normalised), a car (class 3) and a
# person below the score: the last two must not come out.
BOXES = [[0.1, 0.1, 0.9, 0.3], [0.2, 0.6, 0.8, 0.8], [0.0, 0.0, 0.5, 0.5], [0.3, 0.4, 0.6, 0.5]]
SCORES = [0.9, 0.7, 0.95, 0.2]
CLASSES = [1.0, 1.0, 3.0, 1.0]


class DenseAt(DensePersonHead):
    """A dense head that finds people at fixed cells with a fixed heat."""

    def __init__(self, cells: list[tuple[int, int, float, float]]) -> None:
        super().__init__(DenseHeadSpec(in_size=TINY.hidden_size, patch_size=TINY.patch_size))
        self.cells = cells  # (row, column, half size in cells, heat logit)

    def forward(self, patch_tokens: torch.Tensor, fine: torch.Tensor | None = None) -> DenseOutput:
        b, gh, gw, _ = patch_tokens.shape
        heat = torch.full((b, 1, 2 * gh, 2 * gw), -10.0)
        ltrb = torch.ones(b, 4, 2 * gh, 2 * gw)
        for r, c, half, logit in self.cells:
            heat[:, 0, r, c] = logit
            ltrb[:, :, r, c] = half
        return DenseOutput(heat_logits=heat, ltrb_cells=ltrb, stride_px=8)


def _perception(config: PipelineConfig, cells=()) -> EscortPerception:
    parts = random_parts(TINY, features=FEATURES, window=8, seed=0)
    parts.dense_head = DenseAt(list(cells))
    parts.real_detector = RealDetectorSpec()
    return EscortPerception(parts, config)


def _image(h: int = 128, w: int = 192) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, size=(h, w, 3), dtype=np.uint8)


def test_graph_reading_keeps_people_above_the_score_as_xyxy(fake_store) -> None:
    path = fake_store(BOXES, SCORES, CLASSES)
    boxes, scores = OnnxPersonDetector(path, RealDetectorSpec(min_score=0.4))(_image())
    assert scores.tolist() == pytest.approx([0.9, 0.7])
    # (y1, x1, y2, x2) -> (x1, y1, x2, y2)
    assert torch.allclose(boxes, torch.tensor([[0.1, 0.1, 0.3, 0.9], [0.6, 0.2, 0.8, 0.8]]))


def test_fusion_drops_dense_duplicates_and_demotes_dense_only_boxes() -> None:
    spec = RealDetectorSpec(dense_only_score=0.5, merge_iou=0.5)
    real = torch.tensor([[0.1, 0.1, 0.3, 0.9]])
    dense = torch.tensor([[0.11, 0.1, 0.31, 0.88], [0.6, 0.2, 0.8, 0.8], [0.0, 0.0, 0.1, 0.1]])
    dense_scores = torch.tensor([0.9, 0.6, 0.4])
    boxes, scores, from_real, shared, _ = fuse_boxes(
        real, torch.tensor([0.8]), dense, dense_scores, spec, 0.3, 10
    )
    assert from_real.tolist() == [True, False, False]
    assert shared.tolist() == [True, False, False]  # both found the first person
    # the first dense box is the real one's person: one box for them, the real one's
    assert boxes.shape == (3, 4)
    assert boxes[0].tolist() == pytest.approx(real[0].tolist())
    # dense-only heat 0.6 -> 0.36 (kept by the 0.3 threshold), 0.4 -> 0.24 (not)
    assert scores.tolist() == pytest.approx([0.8, 0.36, 0.24])
    assert int((scores >= 0.3).sum()) == 2


def test_a_dense_box_around_a_group_the_real_detector_boxed_is_no_extra_person() -> None:
    # A real street: the dense head draws one tall box around two walkers the real
    # detector boxed one by one. That box is no person the real detector missed.
    spec = RealDetectorSpec(dense_only_score=0.5)
    walkers = torch.tensor([[0.38, 0.38, 0.48, 0.80], [0.47, 0.33, 0.56, 0.79]])
    group = torch.tensor([[0.33, 0.03, 0.54, 0.96]])
    boxes, _, from_real, _, _ = fuse_boxes(
        walkers, torch.tensor([0.9, 0.8]), group, torch.tensor([0.9]), spec, 0.3, 10
    )
    assert from_real.tolist() == [True, True]
    # A close person the real detector missed, with a far one visible beside their legs,
    # is kept: the far person is much shorter than the box that holds them.
    close = torch.tensor([[0.30, 0.00, 0.70, 1.00]])
    far = torch.tensor([[0.55, 0.40, 0.60, 0.60]])
    boxes, _, from_real, _, _ = fuse_boxes(
        far, torch.tensor([0.9]), close, torch.tensor([0.9]), spec, 0.3, 10
    )
    assert from_real.tolist() == [True, False]
    assert boxes[1].tolist() == pytest.approx(close[0].tolist())
    # ... and so is a dense box beside the walkers, holding neither of them.
    beside = torch.tensor([[0.60, 0.03, 0.80, 0.96]])
    _, _, from_real, _, _ = fuse_boxes(
        walkers, torch.tensor([0.9, 0.8]), beside, torch.tensor([0.9]), spec, 0.3, 10
    )
    assert from_real.tolist() == [True, True, False]


def test_when_the_dense_head_leads_its_boxes_win_and_keep_their_heat() -> None:
    spec = RealDetectorSpec(dense_only_score=0.5, real_only_score=0.6)
    real = torch.tensor([[0.1, 0.1, 0.3, 0.9], [0.6, 0.1, 0.7, 0.5], [0.8, 0.1, 0.9, 0.5]])
    dense = torch.tensor([[0.11, 0.1, 0.31, 0.88], [0.0, 0.0, 0.1, 0.1]])
    real_scores, dense_scores = torch.tensor([0.8, 0.7, 0.5]), torch.tensor([0.9, 0.4])
    boxes, scores, from_real, shared, _ = fuse_boxes(
        real, real_scores, dense, dense_scores, spec, 0.3, 10, "dense"
    )
    # the dense box for the shared person, with its heat; the dense-only box's heat as it
    # is; a real-only box demoted, 0.7 -> 0.35 (kept by the 0.3 threshold), 0.5 -> 0.25 (not)
    assert scores.tolist() == pytest.approx([0.9, 0.4, 0.35, 0.25])
    assert from_real.tolist() == [False, False, True, True]
    assert shared.tolist() == [True, False, False, False]
    assert boxes[0].tolist() == pytest.approx(dense[0].tolist())
    assert int((scores >= 0.3).sum()) == 3


def test_the_real_only_score_is_checked_when_the_model_is_read() -> None:
    assert RealDetectorSpec.from_json({"real_only_score": 0.5}).real_only_score == 0.5
    with pytest.raises(ValueError, match="real_only_score"):
        RealDetectorSpec.from_json({"real_only_score": 1.5})


def test_the_detector_the_escortee_is_seen_by_leads() -> None:
    vote = PrimaryVote(RealDetectorSpec(vote_frames=10, vote_min=4))
    assert vote.primary == "real"  # before anyone is matched: a robot meets real people
    for _ in range(3):
        vote.record(subject_from_real=False)
    assert vote.primary == "real"  # too few matches yet
    vote.record(subject_from_real=False)
    assert vote.primary == "dense"
    for _ in range(10):
        vote.record(subject_from_real=True)
    assert vote.primary == "real"
    vote.reset()
    assert vote.primary == "real"


def test_an_escortee_both_detectors_see_casts_no_vote() -> None:
    """A real-image detector that sees half the rendered people (NanoDet) must not take the
    lead from the dense head, which sees all of them: a shared box says nothing about
    which detector the escortee depends on; the matches only one of them found decide."""
    vote = PrimaryVote(RealDetectorSpec(vote_frames=10, vote_min=4))
    for _ in range(20):
        vote.record(subject_from_real=True, shared=True)
    assert vote.primary == "real"  # no votes yet: the default
    for k in range(20):  # half shared, half the dense head's alone
        vote.record(subject_from_real=k % 2 == 0, shared=k % 2 == 0)
    assert vote.primary == "dense"


def test_pipeline_fuses_the_fetched_detector_into_people(fake_store) -> None:
    fake_store(BOXES, SCORES, CLASSES)
    # one dense person far from both real ones, heat sigmoid(3) = 0.95 (above 0.7)
    perception = _perception(PipelineConfig(real_detector="on"), cells=[(2, 10, 1.0, 3.0)])
    assert perception.uses_real_detector
    found = perception.detect(_image())
    assert found.boxes_px.shape[0] == 3
    # the real boxes in the input's pixels (192 x 128)
    px = found.boxes_px[:2].tolist()
    assert px[0] == pytest.approx([0.1 * 192, 0.1 * 128, 0.3 * 192, 0.9 * 128], abs=1e-3)
    assert px[1] == pytest.approx([0.6 * 192, 0.2 * 128, 0.8 * 192, 0.8 * 128], abs=1e-3)
    assert found.vectors.shape[0] == 3  # every person has a ReID vector


def test_without_the_fetched_detector_auto_warns_and_on_refuses(fake_store, caplog) -> None:
    with caplog.at_level(logging.WARNING):
        perception = _perception(PipelineConfig(real_detector="auto"))
    assert not perception.uses_real_detector
    assert "models fetch ssdlite-person" in caplog.text
    with pytest.raises(ValueError, match="models fetch ssdlite-person"):
        _perception(PipelineConfig(real_detector="on"))
    off = _perception(PipelineConfig(real_detector="off"))
    assert not off.uses_real_detector


def test_an_altered_fetched_file_is_refused(fake_store) -> None:
    path = fake_store(BOXES, SCORES, CLASSES)
    assert fetched_path("ssdlite-person") == path
    with path.open("ab") as f:
        f.write(b"\0")
    with pytest.raises(SupplyError, match="sha256"):
        fetched_path("ssdlite-person")
    (path.parent / SOURCE_FILE).write_text("{not json")
    with pytest.raises(SupplyError, match="unreadable"):
        fetched_path("ssdlite-person")


def test_model_folder_round_trips_the_real_detector_and_rejects_bad_values(
    tmp_path: Path,
) -> None:
    parts = random_parts(TINY, features=FEATURES, window=8, seed=0)
    parts.real_detector = RealDetectorSpec(min_score=0.35, dense_only_score=0.6)
    meta = write_model_dir(tmp_path / "m", parts)
    assert read_model_dir(tmp_path / "m").real_detector == parts.real_detector
    data = json.loads(meta.read_text())
    data["real_detector"]["min_score"] = 7
    meta.write_text(json.dumps(data))
    from escort_robot.perception.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="min_score = 7"):
        read_model_dir(tmp_path / "m")
    data["real_detector"] = {"name": "ssdlite-person", "colour": 1}
    meta.write_text(json.dumps(data))
    with pytest.raises(CheckpointError, match="unknown keys"):
        read_model_dir(tmp_path / "m")


class FrameTagger:
    """A real-image detector that boxes one standing person whose score tells which frame
    it saw (0.5 + the frame's first pixel / 1000), and counts its runs."""

    def __init__(self) -> None:
        self.seen: list[int] = []

    def __call__(self, image_bgr: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        k = int(image_bgr[0, 0, 0])
        self.seen.append(k)
        return torch.tensor([[0.1, 0.1, 0.4, 0.9]]), torch.tensor([0.5 + k / 1000])


def _frame(k: int) -> np.ndarray:
    image = _image()
    image[0, 0, 0] = k
    return image


def _tagged(config: PipelineConfig, fake_store) -> tuple[EscortPerception, FrameTagger]:
    fake_store(BOXES, SCORES, CLASSES)
    perception = _perception(config)
    tagger = FrameTagger()
    perception.real_detector = tagger  # type: ignore[assignment]
    return perception, tagger


def _seen_frame(found) -> int:
    return round((float(found.scores[0]) - 0.5) * 1000)


@pytest.mark.parametrize(
    ("every", "pipelined", "runs", "used"),
    [
        # every frame, one frame late: frame k fuses what frame k-1 showed (the first its own)
        (1, True, [0, 1, 2, 3, 4, 5], [0, 0, 1, 2, 3, 4]),
        # every 2nd frame, one frame late: boxes 1-2 frames old
        (2, True, [0, 2, 4], [0, 0, 0, 2, 2, 4]),
        # every 2nd frame, each run waited for: its own frame, held over the next
        (2, False, [0, 2, 4], [0, 0, 2, 2, 4, 4]),
        (1, False, [0, 1, 2, 3, 4, 5], [0, 1, 2, 3, 4, 5]),
    ],
)
def test_the_real_detector_runs_on_its_schedule_and_its_boxes_join_the_right_frames(
    fake_store, every, pipelined, runs, used
) -> None:
    config = PipelineConfig(
        real_detector="on", real_detector_every_frames=every, real_detector_pipelined=pipelined
    )
    perception, tagger = _tagged(config, fake_store)
    got = [_seen_frame(perception.detect(_frame(k), scheduled=True)) for k in range(6)]
    if perception._real_pending is not None:  # the last run, still in flight
        perception._real_pending.result()
    assert tagger.seen == runs
    assert got == used


def test_a_frame_on_its_own_and_a_reset_leave_no_boxes_of_other_frames(fake_store) -> None:
    config = PipelineConfig(real_detector="on", real_detector_every_frames=2)
    perception, tagger = _tagged(config, fake_store)
    for k in range(3):
        perception.process(_frame(k), k / 30, k)
    # enrolment's frame (on its own) sees itself and does not disturb the robot's stream
    assert _seen_frame(perception.detect(_frame(50))) == 50
    assert _seen_frame(perception.detect(_frame(3), scheduled=True)) == 2
    # a new escort (or sequence): the first frame waits for its own boxes
    perception.reset()
    assert _seen_frame(perception.detect(_frame(77), scheduled=True)) == 77
    assert tagger.seen == [0, 2, 50, 77]


def test_enrolment_from_a_pass_needs_the_real_boxes_of_its_own_frame(fake_store) -> None:
    config = PipelineConfig(real_detector="on", real_detector_every_frames=2)
    perception, tagger = _tagged(config, fake_store)
    first = perception.network_pass(_frame(0), scheduled=True)  # waits for its own boxes
    assert first.real_own
    assert perception.enrol_pass(first) is True
    reference = perception.gallery.reference.clone()
    # the same frame on its own (what enrolment did before): the same reference
    again, _ = _tagged(config, fake_store)
    assert again.enrol(_frame(0))
    assert torch.allclose(again.gallery.reference, reference)
    # a pass that fused an earlier frame's boxes: the caller must enrol on the frame
    later = perception.network_pass(_frame(1), scheduled=True)
    assert not later.real_own and _seen_frame(perception.people_in(later)) == 0
    assert perception.enrol_pass(later) is None
    assert tagger.seen == [0]


def test_a_reset_leaves_the_schedule_to_the_network_thread(fake_store) -> None:
    """In the runtime's two stages a new escort's reset() runs on the perception thread
    while the network thread may be inside a pass: it only asks, and the next pass
    starts the schedule afresh (waiting for its own boxes)."""
    config = PipelineConfig(real_detector="on", real_detector_every_frames=1)
    perception, tagger = _tagged(config, fake_store)
    for k in range(3):
        perception.detect(_frame(k), scheduled=True)
    in_flight = perception._real_pending
    assert in_flight is not None  # frame 2's run, to join frame 3
    perception.reset()
    assert perception._real_pending is in_flight and perception._passes == 3  # untouched
    assert _seen_frame(perception.detect(_frame(9), scheduled=True)) == 9  # its own boxes
    # frame 2's run is dropped: cancelled if it had not started, else finished and unused
    assert in_flight.cancelled() or in_flight.done()
    assert [k for k in tagger.seen if k != 2] == [0, 1, 9]


def test_the_schedule_is_validated() -> None:
    with pytest.raises(ValueError, match="real_detector_every_frames = 0"):
        PipelineConfig(real_detector_every_frames=0)


def test_an_escortee_only_the_dense_head_sees_is_enrolled_from_its_own_heat_and_leads(
    fake_store,
) -> None:
    # the real detector sees someone else; the operator's box is on a dense-only person of
    # heat sigmoid(0.5) = 0.62: under dense_only_score (0.7), above the dense threshold
    fake_store([[0.1, 0.1, 0.9, 0.3]], [0.9])
    cells = [(4, 9, 1.5, 0.5)]
    alone = _perception(PipelineConfig(real_detector="off"), cells=cells).detect(_image())
    assert alone.boxes_px.shape[0] == 1  # the dense head alone: one person
    dense_box = alone.boxes_px[0]
    perception = _perception(PipelineConfig(real_detector="on"), cells=cells)
    found = perception.detect(_image())
    assert found.boxes_px.shape[0] == 1  # fused: demoted under the threshold, not a person
    assert not torch.allclose(found.boxes_px[0], dense_box)
    assert perception.primary_detector == "real"
    assert perception.enrol(_image(), BoxPx(*map(float, dense_box.tolist())))
    # the enrolled box was the dense head's: it leads from the first frame
    assert perception.primary_detector == "dense"
    # without the operator's box, the strict threshold holds: the largest *person*
    perception.reset()
    assert perception.enrol(_image())
    assert perception.primary_detector == "real"


class DenseSides(DensePersonHead):
    """A dense head that finds one person at a cell with the given sides (in cells)."""

    def __init__(self, row: int, col: int, ltrb: tuple[float, ...], logit: float) -> None:
        super().__init__(DenseHeadSpec(in_size=TINY.hidden_size, patch_size=TINY.patch_size))
        self.row, self.col, self.ltrb, self.logit = row, col, ltrb, logit

    def forward(self, patch_tokens: torch.Tensor, fine: torch.Tensor | None = None) -> DenseOutput:
        b, gh, gw, _ = patch_tokens.shape
        heat = torch.full((b, 1, 2 * gh, 2 * gw), -10.0)
        ltrb = torch.ones(b, 4, 2 * gh, 2 * gw)
        heat[:, 0, self.row, self.col] = self.logit
        ltrb[:, :, self.row, self.col] = torch.tensor(self.ltrb)
        return DenseOutput(heat_logits=heat, ltrb_cells=ltrb, stride_px=8)


def test_an_escortee_both_detectors_see_is_enrolled_on_the_dense_heads_lead(fake_store) -> None:
    """A real detector that also sees rendered people (NanoDet sees half of them) must
    not hold the dense head's boxes of the synthetic world's escortee back from the first
    frame: a person both found is enrolled on the dense head's lead."""
    # The real box x 10-30, y 8-64 of the 96x64 input; the dense cell (4, 2) at stride 8
    # is centred at (20, 36): sides of 1.25 and 3.5 cells draw the same box.
    fake_store([[8 / 64, 10 / 96, 1.0, 30 / 96]], [0.9])
    parts = random_parts(TINY, features=FEATURES, window=8, seed=0)
    parts.dense_head = DenseSides(4, 2, (1.25, 3.5, 1.25, 3.5), 3.0)
    parts.real_detector = RealDetectorSpec()
    perception = EscortPerception(parts, PipelineConfig(real_detector="on"))
    found = perception.detect(_image(64, 96))
    assert found.boxes_px.shape[0] == 1 and found.shared is not None and bool(found.shared[0])
    assert perception.primary_detector == "real"
    assert perception.enrol(_image(64, 96))
    assert perception.primary_detector == "dense"


def test_a_missing_detector_falls_back_to_the_one_named_beside_it(fake_store, caplog) -> None:
    """model.json names NanoDet with SSDLite as its fallback: a robot whose setup could
    fetch only SSDLite (no npm client) still sees real people, and says so."""
    fake_store(BOXES, SCORES, CLASSES)  # ssdlite-person only
    parts = random_parts(TINY, features=FEATURES, window=8, seed=0)
    parts.real_detector = RealDetectorSpec(name="nanodet-coco", fallback="ssdlite-person")
    with caplog.at_level(logging.WARNING):
        perception = EscortPerception(parts, PipelineConfig(real_detector="on"))
    assert isinstance(perception.real_detector, OnnxPersonDetector)
    assert "nanodet-coco" in caplog.text and "running ssdlite-person instead" in caplog.text
    # Neither fetched: "on" refuses, naming the fetch of the one asked for.
    parts.real_detector = RealDetectorSpec(name="nanodet-coco", fallback="centernet-coco")
    with pytest.raises(ValueError, match="models fetch nanodet-coco"):
        EscortPerception(parts, PipelineConfig(real_detector="on"))


def test_a_real_detector_outside_the_catalogue_is_refused_when_read() -> None:
    with pytest.raises(ValueError, match=r"real_detector\.name = 'yolo9'"):
        RealDetectorSpec.from_json({"name": "yolo9"})
    with pytest.raises(ValueError, match=r"real_detector\.fallback"):
        RealDetectorSpec.from_json({"name": "nanodet-coco", "fallback": "ssd"})
