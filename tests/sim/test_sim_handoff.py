"""The simulator drives the robot's own hand-off: frames from the simulated camera go
through the runtime's perception worker to the control stack, as in ``run``."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from escort_robot.sim.closed_loop import run_scenario
from escort_robot.sim.live import LiveSim
from escort_robot.sim.oracle import Oracle, OracleFramePerception
from escort_robot.sim.scenario import load_scenario
from escort_robot.sim.sim_camera import LabelBook
from escort_robot.types import BoxPx, Mode, Observation, OperatorCommand


class Spy(OracleFramePerception):
    """The oracle, noting what the robot's worker hands it."""

    def __init__(self, oracle: Oracle) -> None:
        super().__init__(oracle)
        self.enrols: list[int] = []  # frame indices of the enrol calls
        self.calls: list[tuple[int, BoxPx | None, float | None]] = []
        self.books: list[LabelBook] = []

    def use_labels(self, book: LabelBook) -> None:
        self.books.append(book)
        super().use_labels(book)

    def enrol(self, image_bgr: np.ndarray, box: BoxPx | None = None) -> bool:
        self.enrols.append(len(self.calls) + 1)
        return super().enrol(image_bgr, box)

    def process(
        self,
        image_bgr: np.ndarray,
        stamp_s: float,
        frame_index: int,
        predicted_box: BoxPx | None = None,
        ego_speed_mps: float | None = None,
    ) -> Observation:
        self.calls.append((frame_index, predicted_box, ego_speed_mps))
        return super().process(image_bgr, stamp_s, frame_index, predicted_box, ego_speed_mps)


def test_the_closed_loop_perceives_through_the_robots_worker(short_escort: Path) -> None:
    scenario, _ = load_scenario(short_escort)
    cfg_scale = 1280 / 320  # robot camera px per render px (the oracle's boxes)
    spy = Spy(Oracle(scenario.perception, scale=cfg_scale, seed=scenario.seed))
    run = run_scenario(scenario, perception=spy)
    assert len(spy.books) == 1  # the run's camera lent its labels once
    # Every frame, in order, once: the worker's process() interface, not a second one.
    indices = [i for i, _, _ in spy.calls]
    assert indices == list(range(1, len(run.frames) + 1))
    # The escortee is in view from the start: one enrolment, on the first frame.
    assert spy.enrols == [1]
    # The worker asked the stack for the tracker's box and the base's speed at capture:
    # once tracking, perception is told where to look, and that the robot moves.
    assert any(box is not None for _, box, _ in spy.calls[10:])
    assert max(ego for _, _, ego in spy.calls if ego is not None) > 0.3
    # What reached the controller carries the scenario's latency, capture -> observation.
    used = [r.observation for r in run.ticks if r.observation is not None]
    assert used and {o.latency_s for o in used} == {scenario.perception.latency_s}
    assert any(r.decision.mode is Mode.ESCORTING for r in run.ticks)


def test_the_closed_loop_through_the_worker_is_deterministic(short_escort: Path) -> None:
    scenario, _ = load_scenario(short_escort)
    a, b = run_scenario(scenario, seed=3), run_scenario(scenario, seed=3)
    assert [r.command for r in a.ticks] == [r.command for r in b.ticks]
    assert [f.observation for f in a.frames] == [f.observation for f in b.frames]


def test_the_live_sim_runs_the_robots_runtime_and_starts_on_the_operators_start() -> None:
    scenario, _ = load_scenario("follow_to_goal")
    sim = LiveSim(scenario, overrides={"operator": {"port": 0}}, render_wh=(320, 180))
    with sim:
        time.sleep(0.3)
        assert sim.stack.mode is Mode.IDLE and sim.enrolments == 0  # nobody pressed Start
        sim.arm_enrol()  # what the operator page's Start does, then the command
        sim.stack.operator(OperatorCommand.START)
        deadline = time.monotonic() + 10.0
        while sim.stack.mode is not Mode.ESCORTING and time.monotonic() < deadline:
            assert not sim.errors, sim.errors
            time.sleep(0.05)
        assert sim.stack.mode is Mode.ESCORTING
        assert sim.enrolments == 1 and sim.stack.reference_captured
        assert sim.runtime.perception_worker.perceived > 0
    result = sim.runtime.close()
    assert not sim.errors, sim.errors
    assert result.at_rest and result.faults == []
