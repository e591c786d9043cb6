"""`models calibrate-boxes --sim N`: a network's box calibration, measured on the boxes
the robot's own stream of perception reports in the closed loop.

On the rendered test split (single frames, `--data`) and in the closed loop the shipped
network's boxes of the same kind of person disagree: a near person's box top lies 5 %
of their height below the head in the loop and on it in the split (docs/tracking.md,
"Insets by scale"). The tracker ranges the stream's boxes, so this measures those:
escorts drawn as the fuzz draws them (sim.fuzz_draw, from ``seed``: no shipped scenario,
so the scenarios stay a test of the result), each run with the network at
:data:`RENDER_WH` (the demo's resolution), and every frame's perceived people against
its labels through the same tally as the split (tracking.calibration.BoxTally).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

from escort_robot.sim.fuzz import check_draw, one_thread_worker
from escort_robot.tracking.calibration import BoxTally, LabelledPerson
from escort_robot.tracking.geometry import RearCamera
from escort_robot.types import BoxPx

RENDER_WH = (640, 360)
MAX_ESCORTS = 1000


@dataclass(frozen=True)
class LoopJob:
    """One drawn escort for a worker (picklable)."""

    seed: int
    index: int
    model: Path | None
    oracle: bool = False  # the oracle's boxes (the labels'): the measurement's own check


def _scaled(box: BoxPx, s: float) -> BoxPx:
    return BoxPx(box.x1_px * s, box.y1_px * s, box.x2_px * s, box.y2_px * s)


def tally_escort(job: LoopJob) -> BoxTally:
    """Run drawn escort ``job.index`` with the network; its frames' boxes, tallied."""
    from escort_robot.sim.closed_loop import run_scenario
    from escort_robot.sim.fuzz_draw import draw_scenario
    from escort_robot.sim.network_perception import load_network_perception

    scenario = draw_scenario(job.seed, job.index)
    perception = None if job.oracle else load_network_perception(job.model, scenario.venue)
    control_log = logging.getLogger("escort_robot")
    level = control_log.level
    control_log.setLevel(logging.WARNING)  # a transition line per tick would drown the bar
    try:
        run = run_scenario(scenario, perception=perception, render_wh=RENDER_WH)
    finally:
        control_log.setLevel(level)
    cam = RearCamera.from_mount(run.cfg.robot.camera)
    s = cam.width_px / RENDER_WH[0]  # labels in render pixels, perception in the camera's
    tally = BoxTally(cam)
    for frame in run.frames:
        tally.add(
            [d.box for d in frame.observation.people],
            (
                LabelledPerson(_scaled(p.box, s), _scaled(p.full_box, s), p.distance_m)
                for p in frame.labels.people
                if p.box is not None and p.full_box is not None
            ),
        )
    return tally


def measure_in_closed_loop(
    n: int,
    seed: int,
    model: Path | None = None,
    jobs: int = 1,
    on_done: Callable[[int], None] | None = None,
    oracle: bool = False,
) -> BoxTally:
    """Escorts 0..n-1 drawn from ``seed``, their tallies merged; ``on_done(index)`` as
    each finishes. ValueError for an n, seed or jobs out of range. ``oracle``: perceived
    by the oracle instead (boxes on the labels: a calibration of zero insets)."""
    check_draw(n, seed, jobs, "--sim", MAX_ESCORTS)
    specs = [LoopJob(seed, i, model, oracle) for i in range(n)]
    total: BoxTally | None = None

    def add(spec: LoopJob, tally: BoxTally) -> None:
        nonlocal total
        if total is None:
            total = tally
        else:
            total.merge(tally)
        if on_done is not None:
            on_done(spec.index)

    if jobs == 1:
        for spec in specs:
            add(spec, tally_escort(spec))
    else:
        with ProcessPoolExecutor(
            max_workers=min(jobs, n), mp_context=get_context("spawn"), initializer=one_thread_worker
        ) as pool:
            futures = {pool.submit(tally_escort, spec): spec for spec in specs}
            for future in as_completed(futures):
                add(futures[future], future.result())
    assert total is not None  # n >= 1
    return total
