"""Oracle perception: ground-truth labels passed through configurable noise.

Lets the controller be tested in the rendered world without the network: the
escortee's visible box (jittered), missed detections, and identity confusions where a
look-alike is reported instead. Boxes are scaled from the render size to the robot
camera's pixel frame, which is what the tracker's intrinsics describe.
"""

from __future__ import annotations

import numpy as np

from escort_robot.sim.scenario import OraclePerception
from escort_robot.sim.sim_camera import LabelBook
from escort_robot.types import N_ACTIONS, BoxPx, Observation, PersonDetection
from escort_robot.world.identity import is_lookalike
from escort_robot.world.labels import FrameLabels, PersonLabel


class Oracle:
    def __init__(self, spec: OraclePerception, scale: float, seed: int = 0) -> None:
        self.spec = spec
        self.scale = scale  # render px → robot camera px
        self.rng = np.random.default_rng(seed)

    def _box(self, label: PersonLabel) -> BoxPx:
        assert label.box is not None
        b = label.box
        s = self.scale
        jitter = (
            self.rng.normal(0.0, self.spec.box_noise_px, 4) if self.spec.box_noise_px else (0,) * 4
        )
        return BoxPx(
            b.x1_px * s + jitter[0],
            b.y1_px * s + jitter[1],
            b.x2_px * s + jitter[2],
            b.y2_px * s + jitter[3],
        )

    def observe(self, labels: FrameLabels, stamp_s: float, frame_index: int) -> Observation:
        spec = self.spec
        visible = [
            p
            for p in labels.people
            if p.box is not None and p.visible_fraction >= spec.min_visible_fraction
        ]
        people = tuple(
            PersonDetection(box=self._box(p), score=0.9, identity=p.identity) for p in visible
        )
        escortee = next((p for p in visible if p.is_escortee), None)
        if escortee is not None and self.rng.random() < spec.miss_probability:
            escortee = None
        chosen = escortee
        if spec.identity_confusion > 0.0:
            lookalikes = [p for p in visible if not p.is_escortee and is_lookalike(p.identity)]
            if lookalikes and self.rng.random() < spec.identity_confusion:
                chosen = lookalikes[int(self.rng.integers(len(lookalikes)))]
        subject = None
        probs: tuple[float, float, float] | None = None
        if chosen is not None:
            subject = next(d for d, p in zip(people, visible, strict=True) if p is chosen)
            subject = PersonDetection(subject.box, subject.score, 0.4, chosen.identity)
            p = np.full(N_ACTIONS, 0.05)
            p[int(labels.action)] = 0.9
            if spec.probs_noise > 0:
                p = np.clip(p + self.rng.normal(0.0, spec.probs_noise, N_ACTIONS), 1e-3, None)
            p = p / p.sum()
            probs = (float(p[0]), float(p[1]), float(p[2]))
        return Observation(
            stamp_s=stamp_s,
            frame_index=frame_index,
            subject=subject,
            people=people,
            action_probs=probs,
            latency_s=spec.latency_s,
        )


class OracleFramePerception:
    """The oracle behind the robot's perception interface (``enrol`` / ``process``): it
    reads each frame's labels from the simulated camera's book, not the pixels."""

    def __init__(self, oracle: Oracle, book: LabelBook | None = None) -> None:
        self.oracle = oracle
        self.book = book

    def use_labels(self, book: LabelBook) -> None:
        self.book = book

    def _book(self) -> LabelBook:
        if self.book is None:
            raise RuntimeError("the oracle reads a simulated camera's labels: none given")
        return self.book

    def enrol(self, image_bgr: np.ndarray, box: BoxPx | None = None) -> bool:
        """The reference is taken on the first frame that shows the escortee."""
        e = self._book().of(image_bgr).escortee
        return e is not None and e.box is not None

    def process(
        self,
        image_bgr: np.ndarray,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        return self.oracle.observe(self._book().of(image_bgr), stamp_s, frame_index)
