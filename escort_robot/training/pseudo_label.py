"""Real footage -> a dataset in the escort format, labelled by teachers, not by hand.

``escort-robot dataset label --teacher NAME[,NAME...] --input VIDEO|FOLDER|MCAP --out DIR``
(:mod:`escort_robot.commands.dataset`) runs :func:`label_footage`:

1. every frame through each teacher (real-image detectors fetched by ``models fetch``);
2. **several teachers** are fused box by box (greedy, IoU >= ``agree_iou``): a box at
   least ``agree_min`` (2) of them found is a person (the mean of their boxes); a box
   fewer found is *doubtful*. With two, a box both found is a person. With **one
   teacher**, its boxes from ``sure_score`` are people and those between its own
   threshold and ``sure_score`` are doubtful;
3. identities are kept along time by an IoU tracker (Hungarian assignment of boxes to
   tracks, IoU >= ``track_iou``); a track seen in fewer than ``min_track_frames`` frames
   is doubtful (a flicker), and so is every frame that holds a doubtful person;
4. the frames are cut into sequences of ``sequence_frames`` and written as JPEGs with
   ``annotations.json`` (``labels: "people"``: boxes and identities only; action, gap and
   escortee are placeholders) and a manifest, written last.

Doubtful people are neither found nor missed in training and evaluation (VOC's
"difficult"); the DESIGN measurement behind this: two real-image detectors agreed on
only 55 % of one's boxes over 159 street frames.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from escort_robot.perception.box_ops import pairwise_iou

# A teacher: BGR frame -> (boxes [N, 4] xyxy normalised to the frame, scores [N]).
Teacher = Callable[[np.ndarray], tuple[torch.Tensor, torch.Tensor]]
GENERATOR = "escort_robot.training.pseudo_label"
# Identities of pseudo-labelled people start far above the synthetic world's ranges.
IDENTITY_BASE = {"train": 3_000_000_000, "dev": 3_500_000_000, "test": 4_000_000_000}
IDENTITY_SPAN = 400_000_000


@dataclass(frozen=True)
class LabelConfig:
    agree_iou: float = 0.5  # two teachers' boxes this close are one person
    agree_min: int = 2  # several teachers: a person this many found is sure
    sure_score: float = 0.7  # one teacher: a box from this score is not doubtful
    track_iou: float = 0.3  # a box continues a track from this IoU with its last box
    max_track_gap_frames: int = 5  # a track unseen this long ends
    min_track_frames: int = 3  # shorter tracks are doubtful
    sequence_frames: int = 240  # frames per written sequence
    jpeg_quality: int = 90
    split: str = "train"
    test_fraction: float = 0.0  # the last sequences (this share) go to the test split
    venue_kind: str = "real"

    def __post_init__(self) -> None:
        for name in ("agree_iou", "sure_score", "track_iou", "test_fraction"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} = {v}: must be in [0, 1]")
        if self.split not in IDENTITY_BASE:
            raise ValueError(f"split {self.split!r}: choose train, dev or test")
        for name in ("agree_min", "max_track_gap_frames", "min_track_frames", "sequence_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)}: must be >= 1")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality = {self.jpeg_quality}: must be in 1..100")


@dataclass
class LabelledBox:
    box_px: tuple[float, float, float, float]
    score: float
    doubtful: bool
    track: int = -1


def fuse_teachers(
    found: Sequence[tuple[torch.Tensor, torch.Tensor]], config: LabelConfig
) -> list[tuple[torch.Tensor, float, bool]]:
    """Each teacher's (boxes [N, 4], scores [N]) -> [(box [4], score, doubtful)].

    One teacher: its boxes from ``sure_score`` are sure. Several: each teacher's boxes
    join the people found so far, greedily, best IoU first (IoU with the mean box of a
    person's boxes so far, from ``agree_iou``; a person takes one box of each teacher);
    a person at least ``agree_min`` teachers found is sure, with the mean of their boxes
    and the best score. Two teachers: a box both found is sure, as before."""
    if len(found) == 1:
        boxes, scores = found[0]
        return [
            (b, float(s), float(s) < config.sure_score) for b, s in zip(boxes, scores, strict=True)
        ]
    if not found:
        raise ValueError("fusing no teachers")
    people: list[list[tuple[torch.Tensor, float]]] = []  # per person: (box, score) each
    for boxes, scores in found:
        free = set(range(boxes.shape[0]))
        if people and boxes.numel():
            means = torch.stack([torch.stack([b for b, _ in p]).mean(dim=0) for p in people])
            iou = pairwise_iou(boxes, means)[0]  # [N, people]
            taken: set[int] = set()
            # Greedy on IoU, best pairs first: the standard way to match two box lists.
            for flat in iou.flatten().argsort(descending=True).tolist():
                i, j = divmod(flat, iou.shape[1])
                if float(iou[i, j]) < config.agree_iou:
                    break
                if i not in free or j in taken:
                    continue
                free.discard(i)
                taken.add(j)
                people[j].append((boxes[i], float(scores[i])))
        people.extend([(boxes[i], float(scores[i]))] for i in sorted(free))
    need = min(config.agree_min, len(found))
    out: list[tuple[torch.Tensor, float, bool]] = []
    for person in people:
        box = torch.stack([b for b, _ in person]).mean(dim=0)
        out.append((box, max(s for _, s in person), len(person) < need))
    # Sure people first, in the order they were found (the two-teacher order of before).
    return [p for p in out if not p[2]] + [p for p in out if p[2]]


@dataclass
class _Track:
    ident: int
    box: np.ndarray  # [4] pixels, last seen
    last_frame: int


@dataclass
class IouTracker:
    """Boxes -> track numbers, frame after frame (Hungarian on IoU)."""

    config: LabelConfig
    tracks: list[_Track] = field(default_factory=list)
    next_id: int = 0

    def step(self, frame: int, boxes_px: list[np.ndarray]) -> list[int]:
        live = [t for t in self.tracks if frame - t.last_frame <= self.config.max_track_gap_frames]
        self.tracks = live
        ids = [-1] * len(boxes_px)
        if live and boxes_px:
            iou = pairwise_iou(
                torch.tensor(np.array(boxes_px), dtype=torch.float32),
                torch.tensor(np.array([t.box for t in live]), dtype=torch.float32),
            )[0].numpy()
            rows, cols = linear_sum_assignment(-iou)
            for r, c in zip(rows, cols, strict=True):
                if iou[r, c] >= self.config.track_iou:
                    t = live[c]
                    t.box, t.last_frame = boxes_px[r], frame
                    ids[r] = t.ident
        for i, box in enumerate(boxes_px):
            if ids[i] < 0:
                t = _Track(self.next_id, box, frame)
                self.next_id += 1
                self.tracks.append(t)
                ids[i] = t.ident
        return ids


@dataclass
class LabelReport:
    frames: int
    sequences: int
    people: int  # sure person boxes
    doubtful_people: int
    doubtful_frames: int
    teachers: list[str]
    splits: dict[str, list[str]]

    def to_json(self) -> dict[str, object]:
        return dict(self.__dict__)


def label_footage(
    frames: Iterable[tuple[int, float, np.ndarray]],
    teachers: dict[str, Teacher],
    out_dir: Path,
    fps: float,
    config: LabelConfig | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> LabelReport:
    """Label ``frames`` ((index, stamp_s, BGR image)) into a dataset folder ``out_dir``."""
    import cv2

    from escort_robot.world.dataset_format import (
        FrameRecord,
        Manifest,
        PersonRecord,
        SequenceAnnotations,
        SequenceEntry,
        require_empty_folder,
        write_json,
    )

    config = config or LabelConfig()
    if not teachers:
        raise ValueError("no teacher: fetch one with `escort-robot models fetch`")
    require_empty_folder(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # Pass 1: teachers, fusion, tracks; frames go to disk as they come (footage can be long).
    per_frame: list[list[LabelledBox]] = []
    stamps: list[float] = []
    size: tuple[int, int] | None = None
    tracker = IouTracker(config)
    staging = out_dir / ".frames"
    staging.mkdir()
    iterable = progress(frames) if progress is not None else frames
    for k, (_index, stamp_s, image) in enumerate(iterable):
        h, w = image.shape[:2]
        if size is None:
            size = (w, h)
        elif size != (w, h):
            raise ValueError(
                f"frame {k} of the input (counting from 0) is {w}x{h}, the first was "
                f"{size[0]}x{size[1]}: a labelled dataset's frames share one size; label "
                "footage of each size into its own folder"
            )
        scale = torch.tensor([w, h, w, h], dtype=torch.float32)
        # The teachers label the pixels the dataset keeps: the JPEG, decoded as training
        # and evaluation will read it. A person the decoded video scores at the teacher's
        # threshold can fall just below it after JPEG (measured: 0.40 -> 0.37-0.38 on a
        # distant person, docs/real-footage.md), so labels from the raw frame would count
        # a box the stored frame does not hold.
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, config.jpeg_quality])
        if not ok:
            raise OSError(f"frame {k}: cannot encode it as JPEG")
        decoded = cv2.imdecode(jpeg, cv2.IMREAD_COLOR)
        if decoded is None:
            raise OSError(f"frame {k}: cannot decode its own JPEG")
        image = decoded
        found = [teacher(image) for teacher in teachers.values()]
        fused = fuse_teachers(found, config)
        boxes_px = [(box * scale).numpy() for box, _, _ in fused]
        ids = tracker.step(k, boxes_px)
        per_frame.append(
            [
                LabelledBox(tuple(float(v) for v in b), s, d, t)  # type: ignore[arg-type]
                for b, (_, s, d), t in zip(boxes_px, fused, ids, strict=True)
            ]
        )
        stamps.append(stamp_s)
        try:
            (staging / f"{k:08d}.jpg").write_bytes(jpeg.tobytes())
        except OSError as exc:
            raise OSError(f"{staging}: cannot write frame {k}: {exc}") from exc
    if size is None:
        raise ValueError("the input has no frames")
    n = len(per_frame)
    # Pass 2: sequences, splits, identities; the manifest last.
    n_seq = (n + config.sequence_frames - 1) // config.sequence_frames
    n_test = round(n_seq * config.test_fraction) if config.split != "test" else n_seq
    if config.test_fraction > 0 and n_seq > 1:
        n_test = max(1, min(n_seq - 1, n_test))
    splits: dict[str, list[str]] = {"train": [], "dev": [], "test": []}
    entries: list[SequenceEntry] = []
    sure = doubt_people = doubt_frames = 0
    for s in range(n_seq):
        split = "test" if s >= n_seq - n_test else config.split
        name = f"real_{s:05d}"
        lo, hi = s * config.sequence_frames, min(n, (s + 1) * config.sequence_frames)
        seq_dir = out_dir / name / "frames"
        seq_dir.mkdir(parents=True)
        base = IDENTITY_BASE[split] + s * 100_000
        records: list[FrameRecord] = []
        lengths: dict[int, int] = {}
        for k in range(lo, hi):
            for lb in per_frame[k]:
                lengths[lb.track] = lengths.get(lb.track, 0) + 1
        longest = max(lengths, key=lambda t: lengths[t], default=0)
        for j, k in enumerate(range(lo, hi)):
            (staging / f"{k:08d}.jpg").replace(seq_dir / f"{j:06d}.jpg")
            people = []
            for lb in per_frame[k]:
                doubtful = lb.doubtful or lengths[lb.track] < config.min_track_frames
                people.append(
                    PersonRecord(
                        identity=base + lb.track,
                        box=tuple(round(v, 2) for v in lb.box_px),
                        visible_fraction=1.0,
                        distance_m=0.0,
                        is_escortee=False,
                        doubtful=doubtful,
                    )
                )
                sure += not doubtful
                doubt_people += doubtful
            frame_doubtful = any(p.doubtful for p in people)
            doubt_frames += frame_doubtful
            records.append(
                FrameRecord(
                    index=j,
                    file=f"frames/{j:06d}.jpg",
                    stamp_s=round(max(0.0, stamps[k] - stamps[lo]), 4),
                    action="following",
                    gap_m=0.0,
                    escortee=None,
                    people=people,
                    doubtful=frame_doubtful,
                )
            )
        ann = SequenceAnnotations(
            format="escort-robot-sequences",
            format_version=1,
            sequence=name,
            fps=fps,
            width_px=size[0],
            height_px=size[1],
            escortee_identity=base + longest,
            venue_kind=config.venue_kind,
            labels="people",
            labelled_by=",".join(teachers),
            frames=records,
        )
        write_json(out_dir / name / "annotations.json", ann)
        splits[split].append(name)
        entries.append(
            SequenceEntry(
                name=name,
                split=split,
                frames=len(records),
                escortee_identity=base + longest,
                venue_kind=config.venue_kind,
                labels="people",
            )
        )
    staging.rmdir()
    manifest = Manifest(
        format="escort-robot-sequences",
        format_version=1,
        generator=f"{GENERATOR} ({','.join(teachers)})",
        seed=None,
        fps=fps,
        width_px=size[0],
        height_px=size[1],
        splits={k: v for k, v in splits.items() if v},
        identity_ranges={
            k: (IDENTITY_BASE[k], IDENTITY_BASE[k] + IDENTITY_SPAN) for k, v in splits.items() if v
        },
        sequences=entries,
    )
    report = LabelReport(n, n_seq, sure, doubt_people, doubt_frames, list(teachers), splits)
    (out_dir / "labels.json").write_text(json.dumps(report.to_json(), indent=2) + "\n")
    write_json(out_dir / "manifest.json", manifest)
    return report
