"""The simulator in real time, with the operator view: staff press Start on the page.

The control loop runs on the monotonic clock in one thread, a camera thread renders
the venue at ``camera_fps`` through the oracle perception, and the operator server a
third; START (from the page) arms the reference capture on the next frame in which
the escortee is visible. Used by ``escort-robot sim --live`` and the browser test.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from escort_robot.clock import MonotonicClock
from escort_robot.config_load import load_config
from escort_robot.hardware import Prompter
from escort_robot.operator import LatestFrame, OperatorServer
from escort_robot.runtime.loop import ControlLoop
from escort_robot.runtime.stack_factory import build_control_stack, mock_base
from escort_robot.sim.closed_loop import build_world, compose_pose, mount_camera, route_in_odom
from escort_robot.sim.oracle import Oracle
from escort_robot.sim.render import Renderer
from escort_robot.sim.scenario import Scenario


class LiveSim:
    """The whole controller in real time against the mocked base in the rendered venue."""

    def __init__(
        self,
        scenario: Scenario,
        overrides: dict[str, Any] | None = None,
        render_wh: tuple[int, int] = (640, 360),
        camera_fps: float = 15.0,
        prompter: Prompter | None = None,
    ) -> None:
        self.cfg = load_config(scenario.venue, scenario.robot, overrides=overrides)
        self.clock = MonotonicClock()
        self.world = build_world(scenario)
        camera = mount_camera(self.cfg)
        self.render_wh = render_wh
        self.camera_fps = camera_fps
        self.box_scale = render_wh[0] / camera.width_px  # oracle boxes are in camera pixels
        self.renderer = Renderer(camera.scaled(*render_wh), self.world.venue)
        self.oracle = Oracle(scenario.perception, scale=1.0 / self.box_scale, seed=scenario.seed)
        self.base = mock_base(self.cfg, self.clock, connect=True)
        self.start_pose = self.world.robot_start_pose
        self.stack = build_control_stack(
            self.cfg,
            self.base,
            self.clock,
            route=route_in_odom(self.world.route.dense_xy, self.start_pose),
            prompter=prompter,
        )
        self.loop = ControlLoop(self.stack, self.clock, self.cfg.control.rate_hz)
        self.frames = LatestFrame(width_px=render_wh[0])
        self.server = OperatorServer(
            self.stack, self.cfg.operator, frame_source=self.frames.jpeg, on_start=self.arm_enrol
        )
        self.errors: list[BaseException] = []
        self.enrolments = 0
        self._enrol = threading.Event()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._guard(self.loop.run), name="control", daemon=True),
            threading.Thread(target=self._guard(self._camera), name="camera", daemon=True),
        ]

    def arm_enrol(self) -> None:
        """The START hook: drop the old reference, capture the escortee on the next frame."""
        self.stack.set_reference_captured(False)
        self._enrol.set()

    def _guard(self, fn: Callable[[], Any]) -> Callable[[], None]:
        def run() -> None:
            try:
                fn()
            except BaseException as exc:  # surfaced to the caller, not lost in a thread
                self.errors.append(exc)
                self.stack.report_fault("simulator", f"{type(exc).__name__}: {exc}")

        return run

    def _camera(self) -> None:
        rng = np.random.default_rng(0)
        period_s = 1.0 / self.camera_fps
        last_s = next_s = self.clock.now_s()
        frame = 0
        while not self._stop.is_set():
            self.clock.sleep_until(next_s)
            now = self.clock.now_s()
            odom = self.base.true_odometry()
            pose = compose_pose(self.start_pose, odom)
            if now > last_s:
                self.world.step(now - last_s, pose, odom.linear_mps)
            last_s = now
            image, labels = self.renderer.render(self.world, pose, odom.linear_mps, rng)
            frame += 1
            esc = labels.escortee
            if self._enrol.is_set() and esc is not None and esc.box is not None:
                self._enrol.clear()
                self.enrolments += 1
                self.stack.set_reference_captured(True)
            obs = self.oracle.observe(labels, now, frame)
            self.stack.submit(obs)
            self.frames.put(image, obs, box_scale=self.box_scale)
            next_s = max(next_s + period_s, self.clock.now_s())  # late: skip, never burst

    def start(self) -> None:
        for t in self._threads:
            t.start()
        self.server.start()

    def stop(self) -> None:
        self.server.stop()
        self._stop.set()
        self.loop.stop()
        for t in self._threads:
            t.join(timeout=5.0)
        self.stack.shutdown()

    def __enter__(self) -> LiveSim:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
