"""End-to-end runtime benchmark: a real camera spec, the mocked base, real threads.

``escort-robot bench runtime --camera SPEC --json OUT`` runs the threaded runtime for
``duration_s`` with :class:`StandInPerception` (the escortee straight behind, following;
it burns ``perception_cost_s`` of CPU per frame in OpenCV, which like torch releases
the GIL) and reports:

- latency from frame capture to the command of the tick that used it (p50/p99), split
  into capture -> observation and observation -> command;
- frames processed per second, from the capture times of the first and the last frame
  perceived ((n - 1) / their span: a count over the run's duration is a frame short or
  over by where the window falls), and dropped per second (at the camera, before
  perception, and observations the control loop never took), and repeated frames;
- control-loop tick cost and start jitter while perception runs beside it.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from escort_robot.clock import MonotonicClock
from escort_robot.config import CameraMount
from escort_robot.config_load import load_config
from escort_robot.hardware import LogPrompter, open_camera
from escort_robot.runtime.realtime import Runtime, RuntimeOptions
from escort_robot.runtime.stack_factory import build_control_stack, mock_base
from escort_robot.tracking.geometry import RearCamera
from escort_robot.types import BoxPx, Observation, PersonDetection

GOAL_LATENCY_P99_MS = 100.0  # the stand-in's (a fixed cost per frame)
GOAL_JITTER_P99_MS = 2.0
# With a real model (issue 7): every frame of a 30 fps camera, capture -> command p99.
GOAL_MODEL_FPS = 30.0
GOAL_MODEL_LATENCY_P99_MS = 66.0


def sustained_rate(frames: int, span_s: float | None) -> float:
    """Frames a second over ``span_s`` of capture time from the first of ``frames`` to
    the last: ``(frames - 1) / span_s``; 0.0 with fewer than two frames."""
    if frames < 2 or span_s is None or not span_s > 0.0:
        return 0.0
    return (frames - 1) / span_s


def keeps_up(frames: int, span_s: float | None, rate_hz: float) -> bool:
    """``frames`` over ``span_s`` of capture time are at least every frame a
    ``rate_hz`` camera gives in that time: less than half a frame short (the stamps'
    rounding and jitter are far less)."""
    if frames < 2 or span_s is None or not span_s > 0.0:
        return False
    return frames - 1 >= rate_hz * span_s - 0.5


class StandInPerception:
    """A perception stand-in: the escortee straight behind at ``gap_m``, following.

    Enrols on the first frame. ``cost_s``: CPU burnt per frame (repeated Gaussian blurs
    of the frame), so the control loop runs beside a realistic load. ``fail_at_frame``:
    raise RuntimeError on that frame index (fault tests).
    """

    def __init__(
        self,
        mount: CameraMount,
        person_height_m: float = 1.7,
        gap_m: float = 1.5,
        cost_s: float = 0.0,
        fail_at_frame: int | None = None,
    ) -> None:
        camera = RearCamera.from_mount(mount)
        box = camera.clip(camera.project_person(-gap_m, 0.0, person_height_m))
        if box is None:
            raise ValueError(f"a person {gap_m} m behind is not in the camera's view")
        self.box: BoxPx = box
        self.cost_s = cost_s
        self.fail_at_frame = fail_at_frame
        self.frames = 0

    def enrol(self, image_bgr: np.ndarray, box: BoxPx | None = None) -> bool:
        return True

    def process(
        self,
        image_bgr: np.ndarray,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        if self.fail_at_frame is not None and frame_index >= self.fail_at_frame:
            raise RuntimeError(f"stand-in perception failed on purpose at frame {frame_index}")
        self.frames += 1
        if self.cost_s > 0.0:
            _burn(image_bgr, self.cost_s)
        person = PersonDetection(self.box, score=0.9, reid_distance=0.3)
        return Observation(
            stamp_s=stamp_s,
            frame_index=frame_index,
            subject=person,
            people=(person,),
            action_probs=(0.9, 0.05, 0.05),
        )


class StagedStandInPerception(StandInPerception):
    """The stand-in in two stages (runtime.perception_port.StagedPerception): a network
    pass burning ``net_s`` of CPU, then finish(). It records which thread ran each stage
    and, per finished frame, the id of the image its pass was run on (tests)."""

    def __init__(self, *args: Any, net_s: float = 0.0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.net_s = net_s
        self.network_threads: set[str] = set()
        self.finish_threads: set[str] = set()
        self.finished: list[tuple[int, int]] = []  # (frame index, id of the pass's image)
        self.fail_in_network = False  # raise RuntimeError in the next network pass

    def network_pass(self, image_bgr: np.ndarray) -> int:
        self.network_threads.add(threading.current_thread().name)
        if self.fail_in_network:
            raise RuntimeError("network pass failed on purpose")
        if self.net_s > 0.0:
            _burn(image_bgr, self.net_s)
        return id(image_bgr)

    def finish(
        self,
        net: Any,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        self.finish_threads.add(threading.current_thread().name)
        self.finished.append((frame_index, int(net)))
        blank = np.zeros((1, 1, 3), np.uint8)
        return self.process(blank, stamp_s, frame_index, predicted_box, ego_speed_mps)


def _burn(image_bgr: np.ndarray, cost_s: float) -> None:
    t_end = time.perf_counter() + cost_s
    while time.perf_counter() < t_end:
        cv2.GaussianBlur(image_bgr, (9, 9), 0)


def _pct_ms(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) * 1e3 if values else float("nan")


def bench_runtime(
    camera_spec: str,
    duration_s: float = 10.0,
    perception_cost_s: float = 0.03,
    priority: int = 0,
    model: Path | None = None,
    perception_overrides: dict[str, Any] | None = None,
    perception_stages: int | None = None,
    venue: str | Path | None = None,
    robot: str | Path | None = None,
) -> dict[str, Any]:
    """Run the runtime for ``duration_s`` on ``camera_spec`` and summarise its timing.

    ``venue`` / ``robot``: the configuration ``run --venue --robot`` would load (its
    control rate, perception settings and limits); the defaults when None.

    ``priority`` > 0 runs the control thread under SCHED_FIFO (``run --rt-priority``).
    ``perception_stages``: RuntimeOptions.perception_stages (None: the runtime's choice).
    ``model``: run that EscortE model (configured by the default ``perception`` section,
    changed by ``perception_overrides``, e.g. backend / threads) instead of the stand-in;
    it enrols the largest person in the first frames, as ``run --start auto`` does.
    """
    from escort_robot.hardware.cameras import folder_camera, opencv_camera

    load_config(venue, robot)  # a bad configuration is refused before the camera opens
    opencv_camera.register()
    folder_camera.register()
    clock = MonotonicClock()
    camera = open_camera(camera_spec, clock)
    camera.connect()
    probe = camera.read()  # the intrinsics must be for the frames' size
    overrides = {"robot": {"camera": {"width_px": probe.width_px, "height_px": probe.height_px}}}
    cfg = load_config(venue, robot, overrides=overrides)
    stack = build_control_stack(cfg, mock_base(cfg, clock), clock, prompter=LogPrompter())
    perception: Any
    if model is None:
        perception = StandInPerception(
            cfg.robot.camera, cfg.tracking.person_height_m, cost_s=perception_cost_s
        )
        described = f"stand-in, {perception_cost_s * 1e3:g} ms of OpenCV work per frame"
    else:
        from escort_robot.perception.pipeline import EscortPerception, PipelineConfig

        settings = PipelineConfig.from_config(cfg.perception, **(perception_overrides or {}))
        perception = EscortPerception.load(model, settings)
        chosen = perception.config  # "auto" resolved for this CPU
        described = (
            f"EscortE {model} ({chosen.backend}"
            f"{', ' + chosen.precision if chosen.backend == 'torch' else ''}, "
            f"{chosen.threads or 'default'} threads)"
        )
    options = RuntimeOptions(
        measure=True, control_priority=priority, perception_stages=perception_stages
    )
    runtime = Runtime(stack, camera, perception, options=options)
    described += f"; {runtime.perception_worker.stages} perception stage(s)"
    runtime.start()
    # The camera's clock runs from connect(), before the model loaded: the frames that went
    # by meanwhile are skipped by the runtime's first read, not dropped while it ran.
    skipped_at_start = runtime.counters()["frames_dropped_at_camera"]
    try:
        clock.sleep_until(clock.now_s() + duration_s)
        # Taken before the stop: braking at the end runs without perception.
        c = runtime.counters()
        # One reading of the frames perceived for the count, the span and the rates.
        perceived, span_s = runtime.perception_worker.perceived_span
        c["frames_perceived"] = perceived
        c["frames_skipped_before_start"] = skipped_at_start
        c["frames_dropped_at_camera"] -= skipped_at_start
        lat = list(runtime.latencies)
        loop = runtime.loop.stats.summary()
    finally:
        result = runtime.close()

    total = [x.command_s - x.capture_s for x in lat]
    perceive = [x.observed_s - x.capture_s for x in lat]
    handoff = [x.command_s - x.observed_s for x in lat]
    dropped = (
        c["frames_dropped_at_camera"]
        + c["frames_dropped_before_perception"]
        + c["frames_dropped_between_stages"]
        + c["observations_dropped_before_control"]
    )
    latency_p99 = _pct_ms(total, 99)
    fps = sustained_rate(perceived, span_s)
    latency_goal = GOAL_LATENCY_P99_MS if model is None else GOAL_MODEL_LATENCY_P99_MS
    return {
        "benchmark": "runtime",
        "camera": camera_spec,
        "frame_size_px": f"{probe.width_px}x{probe.height_px}",
        "duration_s": duration_s,
        "rate_hz": cfg.control.rate_hz,
        "perception": described,
        "perception_stages": runtime.perception_worker.stages,
        "scheduler": runtime.scheduler,
        "latency_capture_to_command_p50_ms": _pct_ms(total, 50),
        "latency_capture_to_command_p99_ms": latency_p99,
        "latency_capture_to_observation_p50_ms": _pct_ms(perceive, 50),
        "latency_observation_to_command_p50_ms": _pct_ms(handoff, 50),
        "frames_processed_per_s": fps,
        "frames_perceived_span_s": span_s,  # capture time from the first to the last
        "frames_perceived_over_duration_per_s": c["frames_perceived"] / duration_s,
        "frames_dropped_per_s": dropped / duration_s,
        "frames_repeated_per_s": c["frames_repeated"] / duration_s,
        "counters": c,
        "control": loop,
        "faults": [f"{f.source}: {f.message}" for f in result.faults],
        "goals": {
            "latency_p99_ms": latency_goal,
            "jitter_p99_ms": GOAL_JITTER_P99_MS,
            "latency_p99_met": latency_p99 <= latency_goal,
            "jitter_p99_met": loop["jitter_p99_ms"] < GOAL_JITTER_P99_MS,
            **(
                {}
                if model is None
                else {
                    "frames_per_s": GOAL_MODEL_FPS,
                    "frames_per_s_met": keeps_up(perceived, span_s, GOAL_MODEL_FPS),
                }
            ),
        },
    }
