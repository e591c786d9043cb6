"""The simulator in real time, with the operator view: staff press Start on the page.

The robot's own runtime (runtime.realtime) runs it: its control, camera and perception
threads on the monotonic clock, the camera being the simulated one (sim.sim_camera) at
``camera_fps``, perception the oracle reading that camera's labels. START (from the
page) arms the runtime's reference capture on the next frame in which the escortee is
visible, as on the robot. Used by ``escort-robot sim --live`` and the browser test.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from escort_robot.clock import MonotonicClock
from escort_robot.config_load import load_config
from escort_robot.hardware import CameraError, Prompter
from escort_robot.operator import LatestFrame, OperatorServer
from escort_robot.runtime.realtime import Runtime, RuntimeOptions
from escort_robot.runtime.stack_factory import build_control_stack, mock_base
from escort_robot.sim.closed_loop import build_world, mount_camera, route_in_odom
from escort_robot.sim.oracle import Oracle, OracleFramePerception
from escort_robot.sim.scenario import Scenario
from escort_robot.sim.sim_camera import LiveSimCamera, SimCamera
from escort_robot.types import Fault, Observation
from escort_robot.world.render import Renderer

# A render late on a busy machine is the simulator's, not a frozen camera: the watchdog
# waits this long (or three sim frames) before it faults the controller.
CAMERA_STALL_S = 2.0


class _SurfacedCamera(LiveSimCamera):
    """A failed render is kept for the caller and read as one bad frame."""

    def __init__(self, errors: list[BaseException], *args: Any) -> None:
        super().__init__(*args)
        self.errors = errors

    def read(self) -> Any:
        try:
            return super().read()
        except CameraError:
            raise
        except Exception as exc:  # surfaced to the caller, not lost in the camera thread
            self.errors.append(exc)
            raise CameraError(f"simulated frame failed: {type(exc).__name__}: {exc}") from exc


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
        self.base = mock_base(self.cfg, self.clock, connect=True)
        self.start_pose = self.world.robot_start_pose
        self.stack = build_control_stack(
            self.cfg,
            self.base,
            self.clock,
            route=route_in_odom(self.world.route.dense_xy, self.start_pose),
            prompter=prompter,
        )
        self.errors: list[BaseException] = []
        renderer = Renderer(camera.scaled(*render_wh), self.world.venue)
        sim_camera = SimCamera(self.world, self.base, self.start_pose, renderer)
        oracle = Oracle(scenario.perception, scale=1.0 / self.box_scale, seed=scenario.seed)
        self.frames = LatestFrame(width_px=render_wh[0])
        self.runtime = Runtime(
            self.stack,
            _SurfacedCamera(self.errors, sim_camera, self.clock, camera_fps),
            OracleFramePerception(oracle, sim_camera.labels),
            options=RuntimeOptions(
                start="operator",
                check_frame_size=False,  # rendered smaller; the oracle scales its boxes
                camera_stall_s=max(CAMERA_STALL_S, 3.0 / camera_fps),
            ),
            frame_sink=self._show,
        )
        self.stack.fault_listeners.append(self._on_fault)
        self.server = OperatorServer(
            self.stack, self.cfg.operator, frame_source=self.frames.jpeg, on_start=self.arm_enrol
        )

    @property
    def enrolments(self) -> int:
        """References captured (one per Start that found the escortee)."""
        return self.runtime.perception_worker.enrolments

    def arm_enrol(self) -> None:
        """The START hook: drop the old reference, capture the escortee on the next frame."""
        self.runtime.arm_enrolment()

    def _show(self, image: np.ndarray, obs: Observation | None) -> None:
        self.frames.put(image, obs, box_scale=self.box_scale)

    def _on_fault(self, fault: Fault) -> None:
        if fault.source == "perception":  # a bug in the simulator's perception: surfaced
            self.errors.append(RuntimeError(f"{fault.source}: {fault.message}"))

    def start(self) -> None:
        self.runtime.start()
        self.server.start()

    def stop(self) -> None:
        self.server.stop()
        result = self.runtime.close()
        if result.crashed is not None:
            self.errors.append(RuntimeError(f"control loop crashed: {result.crashed}"))

    def __enter__(self) -> LiveSim:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
