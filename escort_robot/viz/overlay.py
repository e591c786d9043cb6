"""Overlays on a camera frame: every person's box, the escortee highlighted, a HUD.

Shared by the simulator's video, the demo and the operator view; :func:`draw_review`
is `escort-robot eval --review`'s picture of how a frame's detections counted.
"""

from __future__ import annotations

import cv2
import numpy as np

from escort_robot.types import ACTION_NAMES, Decision, Estimate, Mode, Observation

MODE_BGR: dict[Mode, tuple[int, int, int]] = {
    Mode.IDLE: (160, 160, 160),
    Mode.ACQUIRING: (200, 160, 60),
    Mode.ESCORTING: (60, 180, 60),
    Mode.SLOWING: (40, 200, 230),
    Mode.HALTED: (40, 120, 240),
    Mode.TERMINATED: (60, 60, 200),
    Mode.ARRIVED: (200, 120, 40),
    Mode.FAULT: (40, 40, 230),
}
SUBJECT_BGR = (40, 230, 40)
OTHER_BGR = (200, 200, 200)


def draw_overlay(
    image_bgr: np.ndarray,
    observation: Observation | None,
    decision: Decision | None,
    estimate: Estimate | None,
    speed_mps: float | None = None,
    box_scale: float = 1.0,
    note: str = "",
) -> np.ndarray:
    """A copy of ``image_bgr`` with boxes (scaled by ``box_scale``) and a status panel."""
    img = image_bgr.copy()
    w = img.shape[1]
    thick = max(1, round(w / 400))
    font = max(0.35, w / 1600)
    if observation is not None:
        subject = observation.subject
        for person in observation.people:
            is_subject = subject is not None and person.box == subject.box
            b = person.box
            p1 = (int(b.x1_px * box_scale), int(b.y1_px * box_scale))
            p2 = (int(b.x2_px * box_scale), int(b.y2_px * box_scale))
            colour = SUBJECT_BGR if is_subject else OTHER_BGR
            cv2.rectangle(img, p1, p2, colour, thick * (2 if is_subject else 1))
        if subject is not None and all(subject.box != p.box for p in observation.people):
            b = subject.box
            p1 = (int(b.x1_px * box_scale), int(b.y1_px * box_scale))
            p2 = (int(b.x2_px * box_scale), int(b.y2_px * box_scale))
            cv2.rectangle(img, p1, p2, SUBJECT_BGR, thick * 2)
        if subject is not None:
            b = subject.box
            cv2.putText(
                img,
                "escortee",
                (int(b.x1_px * box_scale), max(12, int(b.y1_px * box_scale) - 4)),
                cv2.FONT_HERSHEY_SIMPLEX,
                font,
                SUBJECT_BGR,
                thick,
                cv2.LINE_AA,
            )
    lines: list[tuple[str, tuple[int, int, int]]] = []
    if decision is not None:
        lines.append((decision.mode.value.upper(), MODE_BGR[decision.mode]))
        lines.append((decision.reason[:60], (235, 235, 235)))
    if estimate is not None and estimate.seen:
        lines.append(
            (f"gap {estimate.gap_m:4.1f} m  rate {estimate.gap_rate_mps:+.2f} m/s", (235, 235, 235))
        )
        probs = "  ".join(
            f"{n[:4]} {p:.2f}" for n, p in zip(ACTION_NAMES, estimate.action_probs, strict=True)
        )
        lines.append((probs, (235, 235, 235)))
    elif estimate is not None:
        lines.append(("escortee not seen", (80, 160, 255)))
    if speed_mps is not None:
        lines.append((f"speed {speed_mps:4.2f} m/s", (235, 235, 235)))
    if note:
        lines.append((note, (235, 235, 235)))
    if lines:
        line_h = int(22 * font / 0.5)
        panel_h = line_h * len(lines) + 8
        panel_w = min(w, int(440 * font / 0.5))
        roi = img[0:panel_h, 0:panel_w]
        img[0:panel_h, 0:panel_w] = (roi * 0.45).astype(np.uint8)
        for i, (text, colour) in enumerate(lines):
            cv2.putText(
                img,
                text,
                (6, line_h * (i + 1)),
                cv2.FONT_HERSHEY_SIMPLEX,
                font,
                colour,
                thick,
                cv2.LINE_AA,
            )
    return img


class VideoSink:
    """MP4 writer that opens on the first frame (its size) and closes cleanly."""

    def __init__(self, path: str, fps: float) -> None:
        self.path = path
        self.fps = fps
        self._writer: cv2.VideoWriter | None = None
        self.frames = 0

    def write(self, image_bgr: np.ndarray) -> None:
        if self._writer is None:
            h, w = image_bgr.shape[:2]
            fourcc = cv2.VideoWriter.fourcc(*"mp4v")
            self._writer = cv2.VideoWriter(self.path, fourcc, self.fps, (w, h))
            if not self._writer.isOpened():
                raise OSError(f"cannot open video writer for {self.path}")
        self._writer.write(image_bgr)
        self.frames += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None


# eval --review: how each detection counted against the labels (evaluation/people.py)
REVIEW_BGR: dict[str, tuple[int, int, int]] = {
    "hit": (60, 200, 60),  # green: a sure person found
    "doubtful": (0, 200, 255),  # amber: on a doubtful person, not counted
    "false": (0, 0, 255),  # red, numbered: counted as a false box
    "missed": (255, 0, 255),  # magenta: a sure person nobody found
    "label": (150, 150, 150),  # grey: a doubtful person's label
}


def draw_review(
    image_bgr: np.ndarray,
    boxes: list[list[float]],
    kinds: list[str],
    missed: list[list[float]],
    doubtful: list[list[float]],
) -> np.ndarray:
    """A copy of the frame with the doubtful labels (grey), the sure people missed
    (magenta), and each detection coloured by ``kinds`` ("hit", "doubtful", "false"); the
    false boxes numbered 1.. in the order given, a legend in the top-left corner."""
    out = image_bgr.copy()
    thick = max(1, round(max(out.shape[:2]) / 640))

    def rect(box: list[float], colour: tuple[int, int, int], width: int) -> None:
        x1, y1, x2, y2 = (round(v) for v in box)
        cv2.rectangle(out, (x1, y1), (x2, y2), colour, width)

    for box in doubtful:
        rect(box, REVIEW_BGR["label"], 1)
    for box in missed:
        rect(box, REVIEW_BGR["missed"], 2 * thick)
    number = 0
    for box, kind in zip(boxes, kinds, strict=True):
        if kind not in ("hit", "doubtful", "false"):
            raise ValueError(f"detection kind {kind!r}: expected hit, doubtful or false")
        rect(box, REVIEW_BGR[kind], 2 * thick if kind == "false" else thick)
        if kind == "false":
            number += 1
            x, y = round(box[0]) + 2, max(round(box[1]) + 14 * thick, 12)
            cv2.putText(
                out, str(number), (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * thick,
                REVIEW_BGR["false"], 2 * thick,
            )  # fmt: skip
    legend = "green found  amber on doubtful  red false (numbered)  magenta missed  grey doubtful"
    cv2.rectangle(out, (0, 0), (min(out.shape[1], 560 * thick), 18 * thick), (0, 0, 0), -1)
    cv2.putText(
        out, legend, (4, 13 * thick), cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thick, (255, 255, 255),
        thick,
    )  # fmt: skip
    return out
