"""Action head, ReID head, dense person head and person vectors."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from torch import nn

from escort_robot.perception import (
    ActionHead,
    ActionHeadSpec,
    ActionStream,
    DenseHeadSpec,
    DensePersonHead,
    PersonFeatureSpec,
    ReidHead,
    ReidHeadSpec,
    SubjectMatcher,
    YolosBackbone,
    YolosSpec,
    choose_reference_person,
    colour_descriptor,
    decode_maps,
    encode_targets,
    people_from_tokens,
    person_vectors,
    pool_box_tokens,
)
from escort_robot.perception.action_head import GEOMETRY_FILTER_RESTART_FRAMES, filter_track

torch.set_num_threads(1)

SMALL_ACTION = ActionHeadSpec(input_size=12, model_size=16, window=10, num_heads=2, mlp_size=32)


def _action_head(seed: int = 0, spec: ActionHeadSpec = SMALL_ACTION) -> ActionHead:
    torch.manual_seed(seed)
    return ActionHead(spec).eval()


def _window(batch: int, spec: ActionHeadSpec = SMALL_ACTION) -> torch.Tensor:
    return torch.randn(
        batch, spec.window, spec.input_size, generator=torch.Generator().manual_seed(7)
    )


# --- action head ----------------------------------------------------------------------------


def test_action_head_shapes_and_attention_sums_to_one_over_valid_frames() -> None:
    head = _action_head()
    valid = torch.ones(3, 10, dtype=torch.bool)
    valid[1, :4] = False
    valid[2, ::2] = False
    with torch.no_grad():
        logits, attention = head(_window(3), valid)
    assert logits.shape == (3, 3)
    assert attention.shape == (3, 10)
    assert torch.allclose(attention.sum(1), torch.ones(3))
    assert bool((attention[~valid] == 0).all())
    assert bool((attention[valid] > 0).all())


def test_default_action_head_takes_a_60_frame_window_of_192() -> None:
    head = ActionHead().eval()
    assert len(head.layers) == 4
    with torch.no_grad():
        logits, attention = head(torch.randn(2, 60, 192), torch.ones(2, 60, dtype=torch.bool))
    assert logits.shape == (2, 3) and attention.shape == (2, 60)


def test_changing_a_masked_frame_does_not_change_the_output() -> None:
    head = _action_head()
    x = _window(1)
    valid = torch.ones(1, 10, dtype=torch.bool)
    valid[0, [2, 5]] = False
    y = x.clone()
    y[0, 2] = 1e6
    y[0, 5] = float("nan")
    with torch.no_grad():
        a = head(x, valid)
        b = head(y, valid)
    assert torch.equal(a.logits, b.logits)
    assert torch.equal(a.attention, b.attention)
    z = x.clone()
    z[0, 3] += 1.0  # a valid frame does matter
    with torch.no_grad():
        assert not torch.equal(head(z, valid).logits, a.logits)


def test_an_all_masked_window_gives_a_finite_output_without_attention() -> None:
    head = _action_head()
    valid = torch.zeros(2, 10, dtype=torch.bool)
    valid[1] = True
    head.train()  # the training path (dropout, no fast path) too
    for mode in (True, False):
        head.train(mode)
        logits, attention = head(_window(2), valid)
        assert bool(torch.isfinite(logits).all())
        assert bool((attention[0] == 0).all())
        assert torch.allclose(attention[1].sum(), torch.tensor(1.0))


def test_attention_pooling_follows_the_paper_equations() -> None:
    head = _action_head(seed=2)
    captured: dict[str, torch.Tensor] = {}
    head.norm.register_forward_hook(lambda _m, _i, out: captured.__setitem__("H", out))
    valid = torch.ones(1, 10, dtype=torch.bool)
    valid[0, 0] = False
    with torch.no_grad():
        logits, attention = head(_window(1), valid)
        h = captured["H"][0]  # [w, d]
        b = (h @ head.attention_vector).squeeze(-1)  # B = H A
        c = torch.softmax(b[1:], dim=0)  # C = softmax(B) over the valid frames
        u = h[1:].T @ c  # u = H^T C
        expected = head.classifier(torch.relu(head.pool(u)))
    assert torch.allclose(attention[0, 1:], c, atol=1e-6)
    assert torch.allclose(logits[0], expected, atol=1e-5)


def test_action_stream_ring_buffer_keeps_the_last_w_frames_in_order() -> None:
    spec = ActionHeadSpec(input_size=2, model_size=4, window=4, num_heads=2, mlp_size=8)
    stream = ActionStream(_action_head(spec=spec), min_valid_frames=2)

    assert stream.push([1.0, 1.0]) is None  # one seen frame: below min_valid_frames
    probs = stream.push([2.0, 2.0])
    assert probs is not None and len(probs) == 3
    assert abs(sum(probs) - 1.0) < 1e-9 and all(0.0 <= p <= 1.0 for p in probs)
    stream.push(None)
    stream.push([4.0, 4.0])
    stream.push([5.0, 5.0])  # overwrites frame 1

    vectors, valid = stream.window_tensors()
    assert vectors[:, 0].tolist() == [2.0, 0.0, 4.0, 5.0]  # oldest first
    assert valid.tolist() == [True, False, True, True]
    assert stream.frames_pushed == 5

    stream.push(None)
    stream.push(None)
    assert stream.push(None) is None  # only frame 5 left in the window
    stream.reset()
    assert stream.num_valid == 0 and stream.frames_pushed == 0


def test_action_stream_matches_the_batched_head() -> None:
    head = _action_head()
    stream = ActionStream(head, min_valid_frames=1)
    frames = _window(1)[0]
    probs = None
    for i in range(10):
        probs = stream.push(None if i == 3 else frames[i])
    valid = torch.ones(1, 10, dtype=torch.bool)
    valid[0, 3] = False
    with torch.no_grad():
        expected = torch.softmax(head(frames[None], valid).logits[0].double(), 0)
    assert probs is not None
    assert torch.allclose(torch.tensor(probs, dtype=torch.float64), expected, atol=1e-6)


# Box (cx, cy, w, h) then ego: the shipped action head's input layout, with the filter.
FILTERED_ACTION = ActionHeadSpec(
    input_size=5, model_size=4, window=60, num_heads=2, mlp_size=8, geometry_filter=(0.2, 0.01)
)


def _walking_boxes(frames: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """(true, detected) [T, 5] vectors: a box shrinking as its person drops back, with
    10 % jitter on its size and 2 % on its centre; the last value stands for ego."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(frames, dtype=torch.float64)
    h = 0.6 - 0.004 * t
    true = torch.stack((0.5 + 0.001 * t, 0.5 + 0.0 * t, 0.3 * h, h, torch.ones_like(t)), 1)
    noisy = true.clone()
    noisy[:, :2] += 0.02 * torch.randn(frames, 2, generator=g, dtype=torch.float64)
    noisy[:, 2:4] *= 1.0 + 0.1 * torch.randn(frames, 2, generator=g, dtype=torch.float64)
    return true.float(), noisy.float()


def test_the_geometry_filter_smooths_detector_jitter_and_keeps_the_trend() -> None:
    spec = FILTERED_ACTION
    stream = ActionStream(_action_head(spec=spec), min_valid_frames=1)
    raw = ActionStream(_action_head(spec=replace(spec, geometry_filter=None)), 1)
    true, noisy = _walking_boxes(60)
    for v in noisy:
        stream.push(v)
        raw.push(v)
    smoothed, _ = stream.window_tensors()
    unfiltered, _ = raw.window_tensors()
    assert torch.equal(unfiltered, noisy)  # without a filter the stream keeps the boxes
    late = slice(30, 60)  # once the filter has settled
    err_raw = (noisy[late, 3] / true[late, 3]).log().abs().mean()
    err_filtered = (smoothed[late, 3] / true[late, 3]).log().abs().mean()
    assert err_filtered < 0.5 * err_raw  # the height (range) jitters far less ...
    assert smoothed[59, 3] < smoothed[30, 3] - 0.08  # ... and still shrinks
    assert torch.equal(smoothed[:, 4], noisy[:, 4])  # ego is not touched

    # After a gap longer than GEOMETRY_FILTER_RESTART_FRAMES the filter starts afresh
    # from the first box; a reset does as well.
    for _ in range(GEOMETRY_FILTER_RESTART_FRAMES + 1):
        stream.push(None)
    stream.push(noisy[5])
    vectors, valid = stream.window_tensors()
    assert valid[-1] and torch.allclose(vectors[-1], noisy[5])
    stream.reset()
    stream.push(noisy[7])
    assert torch.allclose(stream.window_tensors()[0][-1], noisy[7])


def test_training_filters_a_track_exactly_as_the_stream_does() -> None:
    """The head learns on what it will see: filter_track (training) against the stream,
    with missed frames in between."""
    spec = replace(FILTERED_ACTION, window=30, geometry_filter=(0.3, 0.02))
    _, noisy = _walking_boxes(30, seed=3)
    valid = torch.ones(30, dtype=torch.bool)
    valid[[4, 5, 11]] = False
    valid[14:28] = False  # 14 frames unseen: under the restart gap
    stream = ActionStream(_action_head(spec=spec), min_valid_frames=1)
    for v, ok in zip(noisy, valid, strict=True):
        stream.push(v if ok else None)
    streamed, streamed_valid = stream.window_tensors()
    trained = filter_track(noisy, valid, spec)
    assert torch.equal(streamed_valid, valid)
    assert torch.allclose(streamed[valid], trained[valid], atol=1e-6)
    assert not torch.allclose(trained[valid], noisy[valid])


def test_the_geometry_filter_settings_are_checked() -> None:
    base = replace(FILTERED_ACTION, geometry_filter=None)
    with pytest.raises(ValueError, match="geometry_filter"):
        replace(base, geometry_filter=(0.0, 0.1))
    with pytest.raises(ValueError, match="geometry_filter"):
        replace(base, geometry_filter=(0.5, 1.5))
    with pytest.raises(ValueError, match="geometry_offset"):
        replace(base, geometry_filter=(0.5, 0.1), geometry_offset=2)
    # A model folder's JSON gives a list: it becomes the same tuple.
    spec = replace(base, geometry_filter=[0.5, 0.1])  # type: ignore[arg-type]
    assert spec.geometry_filter == (0.5, 0.1)


def test_action_stream_refuses_bad_vectors() -> None:
    stream = ActionStream(_action_head())
    with pytest.raises(ValueError, match=r"\[12\]"):
        stream.push(torch.zeros(5))
    with pytest.raises(ValueError, match="non-finite"):
        stream.push(torch.full((12,), float("nan")))


# --- re-identification ----------------------------------------------------------------------


def _identity_reid(size: int = 3) -> ReidHead:
    """embedding = relu(x): distances are those of the (non-negative) inputs."""
    head = ReidHead(ReidHeadSpec(input_size=size, hidden_size=size, embedding_size=size))
    with torch.no_grad():
        for layer in (head.embed[0], head.embed[2]):
            assert isinstance(layer, nn.Linear)
            layer.weight.copy_(torch.eye(size))
            layer.bias.zero_()
    return head


def test_reid_picks_the_nearest_person_under_the_threshold() -> None:
    matcher = SubjectMatcher(_identity_reid())
    matcher.enrol(torch.tensor([[1.0, 1.0, 1.0]]))
    people = torch.tensor([[4.0, 1.0, 1.0], [1.0, 2.0, 1.0], [1.0, 1.0, 2.2]])

    match = matcher.match(people)

    assert match.subject_index == 1
    assert match.subject_distance == pytest.approx(1.0)
    assert match.distances.tolist() == pytest.approx([3.0, 1.0, 1.2])


def test_reid_subject_absent_when_nobody_is_under_the_threshold() -> None:
    matcher = SubjectMatcher(_identity_reid())  # the paper's 1.5
    matcher.enrol(torch.tensor([[1.0, 1.0, 1.0]]))
    others = torch.tensor([[3.0, 1.0, 1.0], [1.0, 1.0, 3.0]])
    assert matcher.match(others).subject_index is None
    assert matcher.match(torch.zeros(0, 3)).subject_index is None

    matcher.threshold = 2.5  # a venue where the reference drifts more
    assert matcher.match(others).subject_index == 0
    with pytest.raises(ValueError, match="threshold"):
        matcher.threshold = -1.0


def test_reid_enrols_from_several_frames_with_given_box_or_largest_person() -> None:
    matcher = SubjectMatcher(_identity_reid())
    small, large = [0.1, 0.1, 0.2, 0.2], [0.5, 0.2, 0.9, 0.9]
    frame_a = (torch.tensor([small, large]), torch.tensor([[9.0, 9.0, 9.0], [1.0, 1.0, 1.0]]))
    frame_b = (torch.tensor([large, small]), torch.tensor([[3.0, 3.0, 3.0], [9.0, 9.0, 9.0]]))
    frame_c = (torch.zeros(0, 4), torch.zeros(0, 3))  # nobody: skipped

    used = matcher.enrol_frames([frame_a, frame_b, frame_c])

    assert used == 2
    assert matcher.reference is not None
    assert matcher.reference.tolist() == pytest.approx([2.0, 2.0, 2.0])  # mean of the largest

    used = matcher.enrol_frames([frame_a], given_boxes=[torch.tensor(small)])
    assert used == 1 and matcher.reference.tolist() == pytest.approx([9.0, 9.0, 9.0])
    with pytest.raises(ValueError, match="no reference frame"):
        matcher.enrol_frames([frame_c])


def test_choose_reference_person_rules() -> None:
    boxes = torch.tensor([[0.0, 0.0, 0.2, 0.5], [0.5, 0.0, 1.0, 1.0]])
    assert choose_reference_person(boxes) == 1
    assert choose_reference_person(boxes, torch.tensor([0.0, 0.0, 0.2, 0.45])) == 0
    assert choose_reference_person(boxes, torch.tensor([0.3, 0.0, 0.4, 0.1])) is None
    assert choose_reference_person(torch.zeros(0, 4)) is None


def test_matching_before_enrolment_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="enrol"):
        SubjectMatcher(_identity_reid()).match(torch.ones(1, 3))


# --- dense person head ------------------------------------------------------------------


def test_dense_targets_decode_back_to_the_boxes() -> None:
    boxes = [
        torch.tensor([[0.10, 0.20, 0.30, 0.90], [0.55, 0.10, 0.70, 0.60]]),
        torch.tensor([[0.40, 0.30, 0.62, 0.95]]),
        torch.zeros(0, 4),
    ]
    input_hw, stride = (192, 320), 8
    targets = encode_targets(boxes, input_hw, (24, 40), stride)

    found = decode_maps(targets.heatmap, targets.ltrb_cells, input_hw, stride, min_score=0.5)

    for expected, got in zip(boxes, found, strict=True):
        assert got.boxes_xyxy.shape == expected.shape
        order = got.boxes_xyxy[:, 0].argsort()
        assert torch.allclose(got.boxes_xyxy[order], expected, atol=1e-5)
        assert bool((got.scores == 1.0).all())
    per_person = [targets.box_weight[0].sum(), targets.box_weight[1].sum()]
    assert torch.allclose(torch.stack(per_person), torch.tensor([2.0, 1.0]))


def test_nms_decoding_finds_two_people_side_by_side_that_the_peaks_merge() -> None:
    # Two people in a crowd, shoulder to shoulder: their centres fall in neighbouring
    # 8 px cells, so the 3x3 max-pool keeps only the stronger one.
    boxes = [torch.tensor([[0.395, 0.30, 0.435, 0.70], [0.42, 0.32, 0.46, 0.72]])]
    input_hw, stride = (192, 320), 8
    targets = encode_targets(boxes, input_hw, (24, 40), stride)
    heat = targets.heatmap.clone()
    heat[0, 0][heat[0, 0] == 1.0] = torch.tensor([0.9, 0.8])  # distinct peak values

    peaks = decode_maps(heat, targets.ltrb_cells, input_hw, stride, min_score=0.3)[0]
    nms = decode_maps(heat, targets.ltrb_cells, input_hw, stride, 0.3, 50, nms_iou=0.6)[0]

    assert peaks.boxes_xyxy.shape[0] == 1
    assert nms.boxes_xyxy.shape[0] == 2
    assert torch.allclose(nms.scores, torch.tensor([0.9, 0.8]))
    assert torch.allclose(nms.boxes_xyxy, boxes[0], atol=1e-5)


def test_nms_decoding_keeps_one_box_per_person_best_first_and_honours_the_limits() -> None:
    boxes = [torch.tensor([[0.10, 0.20, 0.30, 0.90], [0.55, 0.10, 0.70, 0.60]])]
    input_hw, stride = (192, 320), 8
    targets = encode_targets(boxes, input_hw, (24, 40), stride)
    # Every cell near a person regresses that person's box: all but one are duplicates.
    ltrb = targets.ltrb_cells
    heat = targets.heatmap * torch.tensor([1.0, 0.7]).repeat_interleave(20).repeat(24, 1)
    found = decode_maps(heat, ltrb, input_hw, stride, min_score=0.3, nms_iou=0.5)[0]
    assert found.boxes_xyxy.shape == (2, 4)
    assert bool((found.scores[:-1] >= found.scores[1:]).all())
    assert torch.allclose(found.boxes_xyxy[0], boxes[0][0], atol=1e-5)
    one = decode_maps(heat, ltrb, input_hw, stride, min_score=0.3, max_people=1, nms_iou=0.5)
    assert one[0].boxes_xyxy.shape == (1, 4)
    none = decode_maps(heat, ltrb, input_hw, stride, min_score=1.01, nms_iou=0.5)
    assert none[0].boxes_xyxy.shape == (0, 4) and none[0].scores.shape == (0,)


def test_the_head_decodes_as_its_spec_says_and_checks_the_setting() -> None:
    with pytest.raises(ValueError, match="nms_iou"):
        DenseHeadSpec(nms_iou=1.0)
    with pytest.raises(ValueError, match="nms_iou"):
        DenseHeadSpec(nms_iou=-0.1)
    assert DenseHeadSpec().nms_iou == 0.0  # a head saved before the setting: the peaks
    torch.manual_seed(0)
    head = DensePersonHead(DenseHeadSpec(in_size=32, channels=16, nms_iou=0.5))
    out = head(torch.randn(1, 12, 20, 32))
    got = head.decode(out, (192, 320), min_score=0.0)[0]
    want = decode_maps(out.heat_logits.sigmoid(), out.ltrb_cells, (192, 320), 8, 0.0, 50, 0.5)
    assert torch.equal(got.boxes_xyxy, want[0].boxes_xyxy)


def test_dense_head_maps_are_at_stride_8() -> None:
    head = DensePersonHead(DenseHeadSpec(in_size=32, channels=16))
    out = head(torch.randn(2, 12, 20, 32))
    assert out.heat_logits.shape == (2, 1, 24, 40)
    assert out.ltrb_cells.shape == (2, 4, 24, 40)
    assert bool((out.ltrb_cells >= 0).all())
    assert out.stride_px == 8
    assert torch.allclose(out.heat_logits.sigmoid().mean(), torch.tensor(0.1), atol=0.05)
    detections = head.decode(out, (192, 320), min_score=0.0, max_people=5)
    assert len(detections) == 2 and detections[0].boxes_xyxy.shape == (5, 4)


# --- person vectors -----------------------------------------------------------------------


def _backbone() -> YolosBackbone:
    spec = YolosSpec(
        hidden_size=32,
        num_layers=1,
        num_heads=2,
        mlp_size=32,
        num_detection_tokens=3,
        image_size_hw=(64, 96),
    )
    return YolosBackbone.from_config(spec, seed=0)


def _two_tone(top: tuple[float, float, float], bottom: tuple[float, float, float]) -> torch.Tensor:
    image = torch.zeros(3, 64, 96)
    image[:, :32] = torch.tensor(top)[:, None, None]
    image[:, 32:] = torch.tensor(bottom)[:, None, None]
    return image


def test_colour_descriptor_tells_upper_from_lower_and_is_unit_norm() -> None:
    red, blue = (0.9, 0.1, 0.1), (0.1, 0.1, 0.9)
    images = torch.stack([_two_tone(red, blue), _two_tone(blue, red), _two_tone(red, blue)])
    box = torch.tensor([[0.0, 0.0, 1.0, 1.0]] * 3)
    d = colour_descriptor(images, box, torch.tensor([0, 1, 2]))
    assert d.shape == (3, 3 * 64)
    assert torch.allclose(d.norm(dim=1), torch.ones(3), atol=1e-5)
    assert torch.allclose(d[0], d[2])
    assert (d[0] - d[1]).norm() > 0.5  # same colours, swapped top/bottom


def test_colour_descriptor_of_one_frame_matches_the_batched_path() -> None:
    # The robot's single-frame path samples every box from the one image without copying
    # it per box; it must describe each box exactly as the batched (training) path does.
    image = torch.rand(1, 3, 48, 80, generator=torch.Generator().manual_seed(3))
    boxes = torch.tensor([[0.1, 0.1, 0.4, 0.9], [0.5, 0.0, 0.9, 0.6], [0.0, 0.0, 1.0, 1.0]])
    single = colour_descriptor(image, boxes, torch.zeros(3, dtype=torch.long))
    batched = colour_descriptor(image.expand(2, -1, -1, -1), boxes, torch.tensor([1, 0, 1]))
    assert torch.allclose(single, batched, atol=1e-6)
    red = _two_tone((0.9, 0.1, 0.1), (0.9, 0.1, 0.1))[None]
    whole = colour_descriptor(red, boxes[2:], torch.zeros(1, dtype=torch.long))
    assert torch.allclose(whole[0, :64], whole[0, 64:128], atol=1e-6)  # whole == each half
    none = colour_descriptor(image, torch.zeros(0, 4), torch.zeros(0, dtype=torch.long))
    assert none.shape == (0, 3 * 64)  # a frame with nobody in it


def test_person_vectors_layout_and_gradient() -> None:
    backbone = _backbone()
    out = backbone(torch.randn(2, 3, 64, 96))
    spec = PersonFeatureSpec()
    boxes = torch.tensor([[0.1, 0.1, 0.5, 0.9], [0.5, 0.2, 0.8, 0.7], [0.0, 0.0, 1.0, 1.0]])
    images = torch.rand(2, 3, 120, 160)  # any size: boxes are normalised

    vectors = person_vectors(out, boxes, torch.tensor([0, 0, 1]), images, spec)

    assert vectors.shape == (3, spec.vector_size(32)) == (3, 32 + 192 + 4)
    token_part = vectors[:, :32]
    assert torch.allclose(token_part.norm(dim=1), torch.ones(3), atol=1e-5)
    geometry = torch.tensor([[0.3, 0.5, 0.4, 0.8], [0.65, 0.45, 0.3, 0.5], [0.5, 0.5, 1.0, 1.0]])
    assert torch.allclose(vectors[:, -4:], geometry)
    vectors.sum().backward()  # training the ReID head jointly reaches the backbone
    grad = backbone.vit.layernorm.weight.grad
    assert grad is not None and bool(grad.abs().sum() > 0)
    with pytest.raises(ValueError, match="images_rgb01"):
        person_vectors(out, boxes[:1])


def test_box_pooling_averages_the_tokens_inside_the_box() -> None:
    out = _backbone()(torch.zeros(1, 3, 64, 96))  # a 4 x 6 token grid
    ramp = torch.arange(1.0, 7.0).view(1, 1, 6, 1).expand(1, 4, 6, 1).contiguous()
    out.patch_tokens = ramp  # token value = column + 1
    third_column = torch.tensor([[2 / 6, 0.0, 3 / 6, 1.0]])
    two_columns = torch.tensor([[1 / 6, 0.25, 3 / 6, 0.75]])

    pooled = pool_box_tokens(out, torch.cat([third_column, two_columns]), torch.tensor([0, 0]))

    assert torch.allclose(pooled, torch.tensor([[3.0], [2.5]]), atol=1e-5)


def test_people_from_tokens_keeps_confident_persons() -> None:
    with torch.no_grad():
        out = _backbone()(torch.zeros(1, 3, 64, 96))
    logits = torch.full((1, 3, 2), -5.0)
    logits[0, 0, 0] = 5.0  # token 0: a person
    logits[0, 1, 1] = 5.0  # token 1: no object
    logits[0, 2] = torch.tensor([0.0, 0.3])  # token 2: a person at p = 0.43 only
    out.logits = logits
    people = people_from_tokens(out, 0, min_score=0.5)
    assert people.token_index.tolist() == [0]
    assert torch.equal(people.vectors[0], out.det_tokens[0, 0])
