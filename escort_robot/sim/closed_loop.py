"""The closed-loop simulator: the whole controller drives the mocked base through the
rendered world, and the base's motion moves the camera for the next frame.

The simulated camera (sim.sim_camera) takes a frame at the camera rate, with its labels
beside it; the robot's own perception worker (runtime.perception_worker), stepped on
the fake clock, enrols and turns each frame into an Observation with the robot's
perception interface (the oracle reads the labels, the network the pixels), exactly as
``run`` does; what it hands on reaches the controller after the scenario's latency.
The control loop runs at its own fixed rate on the same clock, so a run is
deterministic and much faster than real time. An oracle scenario with
``perception.labels_from: geometry`` takes its labels from the world's geometry
(world.geometric_labels) and renders pixels only for what needs them (a video, a
recording).

An escortee with a ``behaviour`` (world.escortee_behaviour) hears the robot's prompts.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from escort_robot.clock import FakeClock
from escort_robot.config import Config
from escort_robot.config_load import load_config
from escort_robot.hardware import Frame, RecordingPrompter
from escort_robot.recording.writer import Recorder
from escort_robot.records import TickRecord
from escort_robot.runtime.loop import ControlLoop
from escort_robot.runtime.mailbox import Latest
from escort_robot.runtime.perception_worker import PerceptionJob, PerceptionWorker
from escort_robot.runtime.stack_factory import build_control_stack, mock_base
from escort_robot.sim.oracle import Oracle, OracleFramePerception
from escort_robot.sim.scenario import Scenario, reseeded
from escort_robot.sim.sim_camera import LabelledPerception, SimCamera, compose_pose
from escort_robot.sim.wiring import SimWiring
from escort_robot.types import Mode, Observation, OperatorCommand
from escort_robot.world.camera import PinholeCamera
from escort_robot.world.crowd import CrowdSpec
from escort_robot.world.escortee_behaviour import BehaviourParams, Episode
from escort_robot.world.geometric_labels import GeometricLabeller
from escort_robot.world.identity import IDENTITY_SPLITS
from escort_robot.world.labels import FrameLabels
from escort_robot.world.render import Renderer
from escort_robot.world.route import Route
from escort_robot.world.venue import Venue
from escort_robot.world.world import EscortScript, Segment, World

FINAL_MODES = frozenset({Mode.ARRIVED, Mode.TERMINATED, Mode.FAULT})
SETTLE_S = 0.5  # after the outcome, tick until stopped and this long more (the brake shows)
SETTLE_MAX_S = 10.0
ORACLE_RENDER_WH = (320, 180)


@dataclass(frozen=True)
class FrameRecord:
    """Ground truth and perception for one rendered frame."""

    stamp_s: float
    labels: FrameLabels
    observation: Observation


@dataclass
class _Perceiving:
    """A frame handed to the perception worker, and what its record needs."""

    future: Future[Observation]
    frame: Frame
    labels: FrameLabels
    last_tick: TickRecord | None


@dataclass
class SimRun:
    scenario: Scenario
    cfg: Config
    ticks: list[TickRecord] = field(default_factory=list)
    frames: list[FrameRecord] = field(default_factory=list)
    true_gap_m: list[float] = field(default_factory=list)  # per tick
    escortee_speed_mps: list[float] = field(default_factory=list)  # per tick
    escortee_intent: list[str] = field(default_factory=list)  # per tick: segment or intent
    escortee_willing: list[bool] = field(default_factory=list)  # per tick
    prompts: list[tuple[float, str]] = field(default_factory=list)
    script_starts_s: list[tuple[str, float]] = field(default_factory=list)
    outcome: str = "timeout"
    escortee_identity: int = 0


class _InlineExecutor:
    """Runs each submitted call at once (perception from geometry is cheaper than a
    thread hand-off); the same interface as the worker, and the same results."""

    def submit(
        self, fn: Callable[[PerceptionJob], Observation], job: PerceptionJob
    ) -> Future[Observation]:
        future: Future[Observation] = Future()
        try:
            future.set_result(fn(job))
        except Exception as exc:  # re-raised by result(), as from the worker
            future.set_exception(exc)
        return future

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        pass


def mount_camera(cfg: Config) -> PinholeCamera:
    return PinholeCamera.from_mount(cfg.robot.camera)


def route_in_odom(
    route_xy: np.ndarray, start: tuple[float, float, float]
) -> list[tuple[float, float]]:
    """The route's points expressed in the base's odometry frame (origin = start pose)."""
    x0, y0, yaw0 = start
    c, s = math.cos(yaw0), math.sin(yaw0)
    dx, dy = route_xy[:, 0] - x0, route_xy[:, 1] - y0
    pts = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)
    # Thin the dense polyline to ~0.5 m spacing; pure pursuit interpolates between.
    keep = [0]
    for i in range(1, len(pts)):
        if np.hypot(*(pts[i] - pts[keep[-1]])) >= 0.5:
            keep.append(i)
    if keep[-1] != len(pts) - 1:
        keep.append(len(pts) - 1)
    return [(float(p[0]), float(p[1])) for p in pts[keep]]


def cut_route(route: Route, length_m: float) -> Route:
    """The first ``length_m`` of ``route`` (the whole route when it is shorter)."""
    pts = [route.waypoints[0]]
    left = length_m
    for a, b in itertools.pairwise(route.waypoints):
        seg = math.hypot(b[0] - a[0], b[1] - a[1])
        if seg >= left:
            f = left / seg
            pts.append((a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1])))
            break
        pts.append(b)
        left -= seg
    return Route.from_points(pts, route.corner_radius_m)


def build_world(scenario: Scenario) -> World:
    venue = Venue.generate(seed=scenario.world.seed, kind=scenario.world.kind)
    if scenario.world.light_gain != 1.0:
        venue = replace(venue, light=venue.light * np.float32(scenario.world.light_gain))
    route = venue.route
    if scenario.world.route_length_m is not None:
        route = cut_route(route, scenario.world.route_length_m)
    esc = scenario.escortee
    script = EscortScript(
        segments=tuple(Segment(**s.model_dump()) for s in esc.script),  # the same fields
        follow_gap_m=esc.follow_gap_m,
        walk_speed_mps=esc.walk_speed_mps,
    )
    c = scenario.crowd
    crowd = CrowdSpec(
        count=c.count,
        speed_min_mps=c.speed_min_mps,
        speed_max_mps=c.speed_max_mps,
        crossing_fraction=c.crossing_fraction,
        lookalikes=c.lookalikes,
        standing_fraction=c.standing_fraction,
        seed=c.seed,
        identity_range=IDENTITY_SPLITS["test"],
    )
    behaviour = None
    if esc.behaviour is not None:
        b = esc.behaviour
        behaviour = BehaviourParams(
            **b.model_dump(exclude={"episodes"}),
            episodes=tuple(Episode(**e.model_dump()) for e in b.episodes),  # the same fields
        )
    return World(
        venue,
        route=route,
        script=script,
        crowd=crowd,
        seed=scenario.seed,
        escortee_identity=esc.identity,
        behaviour=behaviour,
    )


def run_scenario(
    scenario: Scenario,
    venue: str | None = None,
    perception: LabelledPerception | None = None,
    render_wh: tuple[int, int] = ORACLE_RENDER_WH,
    on_frame: Callable[[np.ndarray, FrameRecord, TickRecord | None], None] | None = None,
    seed: int | None = None,
    recorder: Recorder | None = None,
    listeners: Sequence[Callable[[TickRecord], None]] = (),
    wiring: SimWiring | None = None,
) -> SimRun:
    """Run one scenario to its outcome (or its duration) and return everything recorded.
    ``perception``: the robot's perception interface on the simulated camera (default:
    the oracle). ``seed``: run it :func:`reseeded` (the crowd too, as `sim --seed` and
    `--seeds`). ``wiring``: a transport between the robot's devices and the world
    (default: none, the stack drives the world's mock base)."""
    if seed is not None:
        scenario = reseeded(scenario, seed)
    cfg = load_config(venue or scenario.venue, scenario.robot)
    world = build_world(scenario)
    camera = mount_camera(cfg)
    render_cam = camera.scaled(*render_wh)
    # The oracle needs no pixels: its labels may come from geometry (the scenario says).
    geometric = (
        GeometricLabeller(render_cam, world.venue)
        if perception is None and scenario.perception.labels_from == "geometry"
        else None
    )
    wants_pixels = on_frame is not None or recorder is not None or wiring is not None
    pixels_needed = geometric is None or wants_pixels  # a wire carries pixels
    renderer = Renderer(render_cam, world.venue) if pixels_needed else None
    if perception is None:
        oracle = Oracle(
            scenario.perception, scale=camera.width_px / render_wh[0], seed=scenario.seed
        )
        perception = OracleFramePerception(oracle)
    latency_s = scenario.perception.latency_s

    clock = FakeClock()
    base = mock_base(cfg, clock, connect=True)
    start_pose = world.robot_start_pose
    prompter = RecordingPrompter()
    route = route_in_odom(world.route.dense_xy, start_pose)
    driver = base if wiring is None else wiring.connect(base, clock)
    # The network's measured box calibration (its model folder's), as on the robot.
    calibration = getattr(perception, "box_calibration", None)
    stack = build_control_stack(
        cfg, driver, clock, route=route, prompter=prompter, box_calibration=calibration
    )
    if wiring is not None:
        stack.listeners.append(wiring.after_tick)  # first: before anyone reads the base
    run = SimRun(scenario, cfg, escortee_identity=scenario.escortee.identity)
    camera_rng = np.random.default_rng(scenario.seed)
    sim_camera = SimCamera(world, base, start_pose, renderer, geometric, camera_rng)
    perception.use_labels(sim_camera.labels)
    frame_period_s = 1.0 / cfg.robot.camera.fps
    next_frame_s = [0.0]
    in_flight: deque[Observation] = deque()  # perceived, not yet delivered (latency)

    def published(obs: Observation) -> Observation:
        return replace(obs, latency_s=latency_s)  # the simulated capture -> observation

    # The robot's perception worker, stepped here: armed at START as the operator does
    # (the reference is captured on the first frame that shows the escortee), its
    # Observations held back for the scenario's latency before the controller sees them.
    perceiver = PerceptionWorker(
        stack,
        perception,
        Latest(),
        start="operator",
        outbox=lambda obs: in_flight.append(published(obs)),
    )
    perceiver.arm()
    if recorder is not None:
        recorder.record_config(cfg, clock.now_s())
        recorder.attach(stack)

    # Perception of frame k runs on a worker thread while the world moves on and frame
    # k+1 renders: its observation is not due before capture + latency, and when that is
    # at least a frame period nothing rendered before then depends on it. Each frame is
    # prepared (enrolment, the predicted box, the base's speed) at its capture, between
    # ticks, and perceived in order, so the run is the same as one done strictly in turn
    # (which is what a shorter latency gets).
    overlap = latency_s >= frame_period_s - 1e-9
    worker: ThreadPoolExecutor | _InlineExecutor = ThreadPoolExecutor(
        max_workers=1, thread_name_prefix="sim-perception"
    )
    if renderer is None:
        worker = _InlineExecutor()  # nothing to overlap with: a hand-off only costs
    pending: deque[_Perceiving] = deque()

    def resolve() -> None:
        p = pending.popleft()
        obs = published(p.future.result())  # re-raises what perception raised
        # Kept for the whole run: without the pixel owners (they scored the frame).
        record = FrameRecord(p.frame.stamp_s, replace(p.labels, owners=None), obs)
        run.frames.append(record)
        if on_frame is not None:
            on_frame(p.frame.image, record, p.last_tick)

    def before_tick(t_s: float) -> None:
        # The camera at its own rate: capture, perceive, and hand on after the latency.
        while t_s >= next_frame_s[0] - 1e-9:
            frame, labels = sim_camera.capture(next_frame_s[0])
            if wiring is not None:
                frame = wiring.frame(frame)
            while pending:
                resolve()
            job = perceiver.prepare(frame)
            future = worker.submit(perceiver.complete, job)
            pending.append(_Perceiving(future, frame, labels, stack.last_record))
            if recorder is not None:
                recorder.record_frame(frame.image, frame.stamp_s)
            if not overlap:
                resolve()
            next_frame_s[0] = frame.stamp_s + frame_period_s
        while pending and pending[0].frame.stamp_s + latency_s <= t_s + 1e-9:
            resolve()
        while in_flight and in_flight[0].stamp_s + latency_s <= t_s + 1e-9:
            stack.submit(in_flight.popleft())
        if wiring is not None:
            wiring.before_tick(t_s)

    def on_tick(record: TickRecord) -> None:
        run.ticks.append(record)
        esc = world.escortee
        pose = compose_pose(start_pose, base.true_odometry())
        run.true_gap_m.append(math.hypot(esc.x_m - pose[0], esc.y_m - pose[1]))
        run.escortee_speed_mps.append(esc.speed_mps)
        run.escortee_intent.append(world.escortee_segment)
        run.escortee_willing.append(world.escortee_willing)
        said = record.decision.prompt
        if said and record.decision.mode is not Mode.TERMINATED:  # an announcement asks nothing
            world.hear_prompt(record.stamp_s, lost=said == cfg.escort.prompt.lost_text)

    stack.listeners.append(on_tick)
    stack.listeners.extend(listeners)
    stack.operator(OperatorCommand.START)
    loop = ControlLoop(stack, clock, cfg.control.rate_hz, before_tick=before_tick)
    final_at: list[float] = []

    def done(record: TickRecord) -> bool:
        if record.decision.mode in FINAL_MODES and not final_at:
            final_at.append(record.stamp_s)
        if not final_at:
            return False
        stopped = abs(record.command.twist.linear_mps) < 1e-3
        settled = stopped and record.stamp_s >= final_at[0] + SETTLE_S
        return settled or record.stamp_s >= final_at[0] + SETTLE_MAX_S

    try:
        loop.run(duration_s=scenario.duration_s, until=done)
        while pending:
            resolve()  # the last frame, captured but not yet due
        stack.shutdown()
    finally:
        worker.shutdown(wait=True, cancel_futures=True)
        if wiring is not None:
            wiring.close()
    run.prompts = list(prompter.records)
    t = 0.0
    for seg in scenario.escortee.script:
        run.script_starts_s.append((seg.kind, t))
        t += seg.duration_s
    final_mode = run.ticks[-1].decision.mode if run.ticks else Mode.IDLE
    run.outcome = {
        Mode.ARRIVED: "arrived",
        Mode.TERMINATED: "terminated",
        Mode.FAULT: "fault",
    }.get(final_mode, "timeout")
    return run
