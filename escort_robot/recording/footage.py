"""A team's own footage, frame by frame: a video file, a folder of images, or an MCAP.

``escort-robot detect`` and ``escort-robot dataset label`` read their ``--input`` with
:func:`open_footage`; every problem is a :class:`FootageError` naming the input and
what was wrong with it (missing, not a video, an empty folder, a recording without
camera frames, a frame that will not decode). With ``skip_bad`` (``detect``: each frame
stands alone) an image file or a recorded frame that will not decode is left out and
listed in :attr:`Footage.skipped` instead, and reading goes on; ``dataset label`` keeps
the error, since a hole in a sequence breaks identities along time.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")


class FootageError(ValueError):
    """The input cannot be read as footage; the message names it."""


@dataclass(frozen=True)
class FootageFrame:
    index: int  # 0-based position in the input
    stamp_s: float  # from the input's frame rate or the recording's stamps
    image_bgr: np.ndarray  # [H, W, 3] uint8
    name: str  # the image file's name, or "<index>" for videos and recordings


@dataclass
class Footage:
    path: Path
    kind: str  # "video" | "folder" | "mcap"
    fps: float
    count: int | None  # frames, where the input says (a video's own count may be off)
    _frames: Iterator[FootageFrame]
    # With skip_bad: the frames left out, name -> why (filled while iterating).
    skipped: dict[str, str] = field(default_factory=dict)
    # A video that stopped decoding before the frame count its header gives: why.
    ended_early: str | None = None

    def __iter__(self) -> Iterator[FootageFrame]:
        return self._frames


def open_footage(
    path: Path | str,
    every: int = 1,
    max_frames: int | None = None,
    default_fps: float = 30.0,
    skip_bad: bool = False,
) -> Footage:
    """Footage of a video, an image folder or an MCAP recording (its camera frames).
    ``skip_bad``: leave out an image or recorded frame that will not decode (listed in
    ``skipped``) instead of raising; an error still when none decodes."""
    p = Path(path)
    if every < 1:
        raise FootageError(f"--every {every}: must be >= 1")
    if not p.exists():
        raise FootageError(f"{p}: no such file or folder")
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise FootageError(f"{p}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        files = files[::every][:max_frames]
        footage = Footage(p, "folder", default_fps / every, len(files), iter(()))
        footage._frames = _folder(p, files, default_fps, footage.skipped if skip_bad else None)
        return footage
    if p.suffix.lower() == ".mcap":
        return _mcap(p, every, max_frames, skip_bad)
    capture = cv2.VideoCapture(str(p))
    if not capture.isOpened():
        raise FootageError(f"{p}: not a video OpenCV can open (or an unsupported format)")
    fps = float(capture.get(cv2.CAP_PROP_FPS)) or default_fps
    total = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    count = None if total <= 0 else len(range(0, total, every))
    if count is not None and max_frames is not None:
        count = min(count, max_frames)
    footage = Footage(p, "video", fps / every, count, iter(()))
    footage._frames = _video(p, capture, fps, every, max_frames, total, footage)
    return footage


def _folder(
    p: Path, files: list[Path], fps: float, skipped: dict[str, str] | None
) -> Iterator[FootageFrame]:
    for i, f in enumerate(files):
        image = cv2.imread(str(f), cv2.IMREAD_COLOR)
        if image is None:
            if skipped is None:
                raise FootageError(f"{f}: not a decodable image")
            skipped[f.name] = "not a decodable image"
            continue
        yield FootageFrame(i, i / fps, image, f.name)
    if skipped is not None and len(skipped) == len(files):
        raise FootageError(f"{p}: none of its {len(files)} images decodes")


def _video(
    p: Path,
    capture: cv2.VideoCapture,
    fps: float,
    every: int,
    max_frames: int | None,
    total: int,
    footage: Footage,
) -> Iterator[FootageFrame]:
    try:
        index = read = 0
        while max_frames is None or index < max_frames:
            ok, image = capture.read()
            if not ok or image is None:
                if read == 0:
                    raise FootageError(f"{p}: the video has no decodable frame")
                # A header's count may be off by a frame or two; more is a cut-off file.
                if total - read > 2:
                    footage.ended_early = (
                        f"the video stopped decoding after frame {read - 1} of the "
                        f"{total} its header gives (cut off or damaged)"
                    )
                return
            if read % every == 0:
                yield FootageFrame(index, read / fps, image, str(index))
                index += 1
            read += 1
    finally:
        capture.release()


def _mcap(p: Path, every: int, max_frames: int | None, skip_bad: bool) -> Footage:
    from escort_robot.recording.reader import RecordingReadError, read_recording

    try:
        rec = read_recording(p, frames=True)
    except RecordingReadError as exc:
        raise FootageError(f"{p}: {exc}") from exc
    frames = rec.frames[::every][:max_frames]
    if not frames:
        raise FootageError(f"{p}: the recording has no camera frames (was it made with frames?)")
    span = frames[-1].stamp_s - frames[0].stamp_s
    fps = (len(frames) - 1) / span if len(frames) > 1 and span > 0 else 30.0 / every

    footage = Footage(p, "mcap", fps, len(frames), iter(()))

    def gen() -> Iterator[FootageFrame]:
        t0 = frames[0].stamp_s
        for i, frame in enumerate(frames):
            try:
                image = frame.image()
            except ValueError as exc:
                if not skip_bad:
                    raise FootageError(f"{p}: frame {i}: {exc}") from exc
                footage.skipped[str(i)] = str(exc)
                continue
            yield FootageFrame(i, frame.stamp_s - t0, image, str(i))
        if skip_bad and len(footage.skipped) == len(frames):
            raise FootageError(f"{p}: none of its {len(frames)} camera frames decodes")

    footage._frames = gen()
    return footage
