"""The robot's rear camera in the simulated world: frames, with their labels beside them.

The closed loop asks :meth:`SimCamera.capture` for a frame at each camera period of its
fake clock; the live simulator reads :class:`LiveSimCamera` (a :class:`Camera`) in real
time. Either way the frames go to the runtime's own perception worker, as a real
camera's do. A perception that reads ground truth (the oracle; the network's enrolment,
which stands for the operator pointing, and its scoring) finds a frame's labels in the
camera's :class:`LabelBook`, by frame index or by the frame's image.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from typing import Protocol

import numpy as np

from escort_robot.clock import Clock
from escort_robot.hardware import Camera, CameraStats, Frame, MockBase, NotConnectedError
from escort_robot.hardware.cameras.camera import FrameCounter
from escort_robot.runtime.perception_port import FramePerception
from escort_robot.types import Odometry
from escort_robot.world.geometric_labels import GeometricLabeller
from escort_robot.world.labels import FrameLabels
from escort_robot.world.render import Renderer
from escort_robot.world.world import World

SOURCE = "sim"


def compose_pose(start: tuple[float, float, float], odom: Odometry) -> tuple[float, float, float]:
    """World pose of the base: the start pose followed by the odometry pose."""
    x0, y0, yaw0 = start
    c, s = math.cos(yaw0), math.sin(yaw0)
    return (x0 + c * odom.x_m - s * odom.y_m, y0 + s * odom.x_m + c * odom.y_m, yaw0 + odom.yaw_rad)


class LabelBook:
    """The labels of the newest ``keep`` frames, found by the frame's image.

    Perception is handed a frame's image (``enrol``, ``process``): the very array the
    simulated camera took, or, when the frame travelled (a ROS 2 camera topic), an
    equal copy. A frame is perceived at most a couple of frames after its capture, so
    a short book is enough. Thread-safe: the closed loop may perceive on a worker.
    """

    def __init__(self, keep: int = 8) -> None:
        self._frames: deque[tuple[np.ndarray, FrameLabels]] = deque(maxlen=keep)
        self._lock = threading.Lock()

    def add(self, frame: Frame, labels: FrameLabels) -> None:
        with self._lock:
            self._frames.append((frame.image, labels))

    def of(self, image: np.ndarray) -> FrameLabels:
        """The labels of the frame whose image ``image`` is (or equals, newest first)."""
        with self._lock:
            frames = list(reversed(self._frames))
        for taken, labels in frames:
            if taken is image:
                return labels
        for taken, labels in frames:
            if taken.size and taken.shape == image.shape and np.array_equal(taken, image):
                return labels
        raise KeyError("no labels for that image: not one of the simulated camera's newest")


class LabelledPerception(FramePerception, Protocol):
    """The robot's perception interface, for a perception that also reads the simulated
    camera's labels (for enrolment or scoring)."""

    def use_labels(self, book: LabelBook) -> None:
        """Read ground truth from ``book`` from now on (one camera, one run)."""
        ...


class SimCamera:
    """Frames of ``world`` seen from the base's true pose, each with its labels.

    ``renderer`` draws the pixels; with ``geometric`` the labels come from the world's
    geometry instead, and the pixels only when a renderer is given too (a video, a
    recording); without pixels each frame gets an image of its own holding none.
    """

    def __init__(
        self,
        world: World,
        base: MockBase,
        start_pose: tuple[float, float, float],
        renderer: Renderer | None,
        geometric: GeometricLabeller | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        if renderer is None and geometric is None:
            raise ValueError("a simulated camera needs a renderer or a geometric labeller")
        self.world = world
        self.base = base
        self.start_pose = start_pose
        self.renderer = renderer
        self.geometric = geometric
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.labels = LabelBook()
        self.frames = 0
        self.epoch_s = 0.0  # the clock's time at the world's t = 0

    def capture(self, stamp_s: float) -> tuple[Frame, FrameLabels]:
        """Move the world on to ``stamp_s`` (the clock's time) and take the frame the
        camera sees then."""
        world = self.world
        odom = self.base.true_odometry()  # ground truth moves the camera, not the report
        pose = compose_pose(self.start_pose, odom)
        dt = stamp_s - self.epoch_s - world.t_s
        if dt > 1e-9:
            world.step(dt, pose, odom.linear_mps)
        if self.geometric is None:
            assert self.renderer is not None
            image, labels = self.renderer.render(world, pose, odom.linear_mps, self.rng)
        else:
            labels = self.geometric.labels(world, pose)
            if self.renderer is not None:  # a video or a recording: the same course, pixels
                image, _ = self.renderer.render(world, pose, odom.linear_mps, self.rng)
            else:
                image = np.zeros((0, 0, 3), np.uint8)  # its own object: the book's key
        self.frames += 1
        frame = Frame(image, stamp_s, self.frames, SOURCE)
        self.labels.add(frame, labels)
        return frame, labels


class LiveSimCamera(Camera):
    """:class:`SimCamera` as a camera the runtime reads in real time, at ``fps``."""

    def __init__(self, camera: SimCamera, clock: Clock, fps: float) -> None:
        self.camera = camera
        self.clock = clock
        self.period_s = 1.0 / fps
        self._next_s: float | None = None
        self._counter = FrameCounter()
        self._connected = False

    def connect(self) -> None:
        if self._next_s is None:  # the world starts with the first connect
            self.camera.epoch_s = self.clock.now_s() - self.camera.world.t_s
        self._connected = True

    def disconnect(self) -> None:
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def read(self) -> Frame:
        if not self._connected:
            raise NotConnectedError("the simulated camera is not connected")
        now = self.clock.now_s()
        if self._next_s is not None:
            self.clock.sleep_until(self._next_s)
            now = self.clock.now_s()
        self._next_s = max((self._next_s or now) + self.period_s, now)  # late: skip
        frame, _ = self.camera.capture(now)
        self._counter.count(frame)
        return frame

    @property
    def stats(self) -> CameraStats:
        return self._counter.stats

    @property
    def info(self) -> dict[str, str]:
        return {
            "source": SOURCE,
            "fps": f"{1.0 / self.period_s:g}",
            "state": "connected" if self._connected else "closed",
        }
