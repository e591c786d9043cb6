"""Training steps learn, and a resumed run continues exactly where the killed one stopped.

Everything runs on a tiny rendered dataset (96x64 frames) and tiny models (hidden 32,
two layers, 64x96 inputs), one thread.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
import torch

from escort_robot.perception.reid import ReidHead, ReidHeadSpec, batch_hard_triplet_loss
from escort_robot.training.action import (
    ActionConfig,
    WindowSampler,
    load_action_head,
    subject_tracks,
    train_action,
)
from escort_robot.training.common import LAST_DIR, DistContext
from escort_robot.training.data import FrameDataset, load_batch
from escort_robot.training.detector import (
    DetectorConfig,
    build_detector,
    detector_losses,
    load_detector,
    make_optimizer,
    train_detector,
)
from escort_robot.training.features import PersonTable, extract_people
from escort_robot.training.reid import PKSampler, ReidConfig, load_reid_head, train_reid
from escort_robot.training.sources import FrameSource, open_source

torch.set_num_threads(1)

SIZE_HW = (64, 96)
TINY = DetectorConfig(
    size_hw=SIZE_HW,
    hidden_size=32,
    num_layers=2,
    num_heads=2,
    mlp_size=64,
    head_channels=16,
    batch_size=4,
    steps=6,
    lr=2e-3,
    warmup_steps=2,
    precision="fp32",
    eval_every=0,
    checkpoint_every_s=0.0,  # a checkpoint after every step
    augment=1.0,
)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from escort_robot.world.dataset_writer import render_dataset

    root = tmp_path_factory.mktemp("escort_tiny") / "data"
    render_dataset(
        root, sequences=3, seed=0, size_wh=(96, 64), frames_per_sequence=70, progress=False
    )
    return root


@pytest.fixture(scope="module")
def train_source(dataset: Path) -> FrameSource:
    return open_source(dataset, False, "train", SIZE_HW)


@pytest.fixture(scope="module")
def table(train_source: FrameSource) -> PersonTable:
    backbone = build_detector(TINY).backbone
    from escort_robot.perception.box_features import PersonFeatureSpec

    return extract_people(
        backbone,
        train_source.frames,
        list(range(len(train_source.frames))),
        train_source.frame_keys(),
        SIZE_HW,
        PersonFeatureSpec(),
    )


LossFn = Callable[[], tuple[torch.Tensor, dict[str, float]]]


def _fit(
    loss_fn: LossFn, params: list[torch.nn.Parameter], steps: int, lr: float
) -> tuple[dict[str, float], dict[str, float]]:
    opt = torch.optim.Adam(params, lr=lr)
    first: dict[str, float] = {}
    last: dict[str, float] = {}
    for i in range(steps):
        loss, parts = loss_fn()
        values = {"loss": float(loss.detach()), **parts}
        if i == 0:
            first = values
        last = values
        opt.zero_grad()
        loss.backward()
        opt.step()
    return first, last


def test_detector_steps_reduce_heatmap_and_box_losses(train_source: FrameSource) -> None:
    torch.manual_seed(0)
    model = build_detector(TINY)
    batch = load_batch(train_source.frames, [0, 10, 20, 30], SIZE_HW)
    first, last = _fit(
        lambda: detector_losses(model, batch, TINY, "fp32"), list(model.parameters()), 15, 2e-3
    )
    assert last["heat"] < 0.7 * first["heat"]
    assert last["giou"] < first["giou"]


def test_detection_tokens_learn_with_the_set_loss(train_source: FrameSource) -> None:
    config = replace(TINY, det_tokens=5, dense_weight=0.0)
    torch.manual_seed(0)
    model = build_detector(config)
    batch = load_batch(train_source.frames, [0, 10, 20, 30], SIZE_HW)
    first, last = _fit(
        lambda: detector_losses(model, batch, config, "fp32"), list(model.parameters()), 15, 2e-3
    )
    assert last["set_ce"] < first["set_ce"]
    assert last["set_l1"] < first["set_l1"]


def test_reid_steps_reduce_the_batch_hard_triplet_loss(table: PersonTable) -> None:
    spec = ReidConfig(features=("tokens", "colour")).feature_spec()
    vectors = table.vectors(spec)
    sampler = PKSampler(table, p=4, k=3, cooccurring_fraction=0.5)
    rows = sampler.sample(seed=0, step=0, rank=0)
    assert rows.numel() == 12
    assert torch.unique(table.identity[rows]).numel() == 4
    torch.manual_seed(0)
    head = ReidHead(ReidHeadSpec(vectors.shape[1], 32, 16))
    first, last = _fit(
        lambda: (batch_hard_triplet_loss(head(vectors[rows]), table.identity[rows]), {}),
        list(head.parameters()),
        20,
        1e-2,
    )
    assert last["loss"] < 0.5 * first["loss"]


def test_action_steps_reduce_cross_entropy(table: PersonTable) -> None:
    config = ActionConfig(
        window=20, model_size=16, num_layers=1, num_heads=2, mlp_size=32, dropout=0.0
    )
    tracks = subject_tracks(table, config.feature_spec())
    sampler = WindowSampler(tracks, config.window, balance=False)
    keys = sampler.sample(16, seed=0, step=0, rank=0)
    v, m = tracks.gather(keys, config.window)
    assert v.shape == (16, 20, tracks.vectors.shape[-1])
    from escort_robot.perception.action_head import ActionHead, ActionHeadSpec

    torch.manual_seed(0)
    head = ActionHead(
        ActionHeadSpec(
            input_size=v.shape[-1],
            model_size=16,
            window=20,
            num_layers=1,
            num_heads=2,
            mlp_size=32,
            dropout=0.0,
        )
    )
    labels = tracks.labels(keys)
    first, last = _fit(
        lambda: (torch.nn.functional.cross_entropy(head(v, m).logits, labels), {}),
        list(head.parameters()),
        20,
        3e-3,
    )
    assert last["loss"] < 0.5 * first["loss"]


class _Killed(Exception):
    pass


class _DiesAfter:
    """A frame dataset that 'kills the job' once ``limit`` frames have been read."""

    def __init__(self, frames: FrameDataset, limit: int) -> None:
        self.frames, self.limit, self.reads = frames, limit, 0

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, Mapping[str, Any]]:
        self.reads += 1
        if self.reads > self.limit:
            raise _Killed
        return self.frames[i]


def _state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_resume_continues_exactly_like_an_uninterrupted_run(
    train_source: FrameSource, tmp_path: Path
) -> None:
    ctx = DistContext()
    frames = train_source.frames
    straight = train_detector(TINY, frames, None, tmp_path / "a", ctx)
    killed = _DiesAfter(frames, limit=3 * TINY.batch_size)  # dies while loading step 4
    with pytest.raises(_Killed):
        train_detector(TINY, killed, None, tmp_path / "b", ctx)
    assert (tmp_path / "b" / LAST_DIR / "train_state.pt").is_file()
    resumed = train_detector(TINY, frames, None, tmp_path / "b", ctx, resume=True)
    a, b = _state(straight), _state(resumed)
    assert a.keys() == b.keys()
    for name in a:
        assert torch.equal(a[name], b[name]), name
    # Resuming it with other settings would silently mix two runs: refused.
    with pytest.raises(ValueError, match="lr"):
        train_detector(replace(TINY, lr=1e-2), frames, None, tmp_path / "b", ctx, resume=True)
    # The last checkpoint loads back into the same detector.
    reloaded = load_detector(tmp_path / "b" / LAST_DIR)
    for name, value in _state(reloaded).items():
        assert torch.equal(value, b[name]), name


SMALL_ACTION = ActionConfig(
    window=20,
    model_size=16,
    num_layers=1,
    num_heads=2,
    mlp_size=32,
    steps=3,
    eval_every=3,
    batch_size=4,
)


def test_reid_and_action_training_write_loadable_heads(table: PersonTable, tmp_path: Path) -> None:
    ctx = DistContext()
    reid_cfg = ReidConfig(
        identities_per_batch=4,
        crops_per_identity=2,
        steps=4,
        eval_every=2,
        hidden_size=16,
        embedding_size=8,
    )
    head, threshold = train_reid(reid_cfg, table, table, tmp_path / "reid", ctx, 32)
    loaded, features, saved_threshold = load_reid_head(
        tmp_path / "reid" / LAST_DIR / "reid_head.safetensors"
    )
    assert features.use_tokens and features.use_colour and not features.use_geometry
    assert saved_threshold == pytest.approx(threshold)  # calibrated on dev, saved with it
    vectors = table.vectors(features)[:5]
    with torch.no_grad():
        assert torch.allclose(loaded(vectors), head.eval()(vectors))
    train_action(SMALL_ACTION, table, table, tmp_path / "action", ctx)
    action_head, _ = load_action_head(tmp_path / "action" / "last" / "action_head.safetensors")
    assert action_head.spec.window == 20


def test_an_action_head_trained_with_a_geometry_filter_carries_it(
    table: PersonTable, tmp_path: Path
) -> None:
    """The filter is part of the saved head, pointed at the box part of its vectors."""
    ctx = DistContext()
    cfg = replace(SMALL_ACTION, geometry_filter=(0.2, 0.01))
    train_action(cfg, table, table, tmp_path / "a", ctx)
    head, features = load_action_head(tmp_path / "a" / "last" / "action_head.safetensors")
    assert head.spec.geometry_filter == (0.2, 0.01)
    d = head.spec.input_size
    assert features.use_geometry and not features.use_ego
    assert head.spec.geometry_offset == d - 4  # tokens, colour, then the box
    with pytest.raises(ValueError, match="geometry_filter needs the geometry"):
        replace(cfg, features=("tokens", "colour")).feature_spec()


def test_make_optimizer_leaves_embeddings_and_norms_undecayed() -> None:
    model = build_detector(TINY)
    opt = make_optimizer(model, 1e-3, 0.05)
    decayed = {id(p) for p in opt.param_groups[0]["params"]}
    pos = model.backbone.vit.embeddings.position_embeddings
    assert id(pos) not in decayed
    weight = dict(model.named_parameters())[
        "backbone.vit.encoder.layer.0.intermediate.dense.weight"
    ]
    assert id(weight) in decayed


def test_the_ego_feature_is_the_robots_speed_from_the_labels(
    dataset: Path, train_source: FrameSource, table: PersonTable
) -> None:
    from escort_robot.world.dataset_format import read_manifest, read_sequence

    spec = ActionConfig(features=("geometry", "ego")).feature_spec()
    with pytest.raises(ValueError, match="robot's speed per frame"):
        table.vectors(spec)  # a table without speeds: refused, not zero-filled
    assert train_source.ego_speed is not None
    with_ego = table.with_ego_speed(train_source.ego_speed)
    vectors = with_ego.vectors(spec)
    assert vectors.shape == (table.boxes.shape[0], 5)
    # Each row's last value is the robot's speed in that row's frame, as labelled.
    manifest = read_manifest(dataset)
    names = manifest.sequences_in("train")
    labelled = {
        (s, f.index): f.robot.speed_mps
        for s, name in enumerate(names)
        for f in read_sequence(dataset, name).frames
        if f.robot is not None
    }
    for row in range(0, table.boxes.shape[0], 17):
        frame = int(table.frame[row])
        key = (int(table.sequence[frame]), int(table.time_index[frame]))
        assert vectors[row, -1].item() == pytest.approx(labelled[key], abs=1e-6)
    assert max(labelled.values()) > 0.3  # the stand-in robot does drive
    with pytest.raises(ValueError, match="ego speeds for a table"):
        table.with_ego_speed([0.0])


def test_action_windows_on_detected_boxes_mask_the_frames_the_detector_missed(
    table: PersonTable,
) -> None:
    from escort_robot.training.features import _matched_boxes

    gt = torch.tensor([[0.1, 0.1, 0.3, 0.9], [0.6, 0.2, 0.8, 0.8]])
    found = torch.tensor([[0.61, 0.22, 0.79, 0.75], [0.0, 0.0, 0.05, 0.05]])
    matched = _matched_boxes([gt], [found])
    assert torch.isnan(matched[0]).all()  # nothing overlaps the first person
    assert torch.equal(matched[1], found[0])

    spec = ActionConfig(features=("geometry",), boxes="detected").feature_spec()
    with pytest.raises(ValueError, match="extracted with the detector"):
        subject_tracks(table, spec, detected=True)
    # A detector that narrows every box by 20 % and misses every third person.
    det = table.boxes.clone()
    cx = 0.5 * (det[:, 0] + det[:, 2])
    half = 0.4 * (det[:, 2] - det[:, 0])
    det[:, 0], det[:, 2] = cx - half, cx + half
    det[::3] = float("nan")
    with_det = replace(table, detected_boxes=det)
    truth = subject_tracks(with_det, spec)
    seen = subject_tracks(with_det, spec, detected=True)
    assert seen.valid.sum() < truth.valid.sum()
    assert bool((seen.valid <= truth.valid).all())
    both = seen.valid & truth.valid
    width_ratio = seen.vectors[..., 2][both] / truth.vectors[..., 2][both]
    assert torch.allclose(width_ratio, torch.full_like(width_ratio, 0.8), atol=1e-4)


def test_person_vector_cache_follows_the_frames_not_the_folder(tmp_path: Path) -> None:
    """A folder rendered again with other sequences gets fresh person vectors (not the
    cached ones of what was there before); a copy of a folder reuses the cache."""
    import shutil

    from escort_robot.training.runner import people_table
    from escort_robot.world.dataset_writer import render_dataset

    cache = tmp_path / "cache"
    root = tmp_path / "data"

    def table_of(folder: Path) -> PersonTable:
        source = open_source(folder, False, "train", SIZE_HW)
        return people_table(source, None, "none", SIZE_HW, cache, "fp32", False)

    render_dataset(
        root, sequences=3, seed=0, size_wh=(96, 64), frames_per_sequence=12, progress=False
    )
    first = table_of(root)
    assert len(first.time_index) == 12
    shutil.rmtree(root)
    render_dataset(
        root, sequences=3, seed=0, size_wh=(96, 64), frames_per_sequence=20, progress=False
    )
    second = table_of(root)
    assert len(second.time_index) == 20  # not the 12 frames cached for the old render
    cached = sorted(cache.iterdir())
    assert len(cached) == 2

    copy = tmp_path / "copy"
    shutil.copytree(root, copy)
    again = table_of(copy)
    assert sorted(cache.iterdir()) == cached  # the copy's frames were found in the cache
    assert torch.equal(again.boxes, second.boxes)
