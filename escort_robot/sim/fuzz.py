"""`sim --fuzz N --seed S`: N escorts nobody wrote, each checked against the invariants.

Escort i is drawn by sim.fuzz_draw from (S, i) and run through the same closed loop as
every scenario (sim.closed_loop.run_scenario: frame -> perception -> control stack ->
mocked base); sim.invariants then judges the run. The outputs, in ``out``:

- ``fuzz.json``: the fuzz's seed, perception, and one row per escort (index, name,
  venue, outcome, simulated and wall seconds, how much faster than real time, the
  escortee's behaviour in brief, every invariant's verdict, and the tracked gap's error
  against the true one), plus violations counted by invariant and the gap errors over
  the runs; rewritten after every run, so an interrupted fuzz keeps what it has
  measured;
- ``violations/NAME.yaml``: the scenario of each escort that broke an invariant. It
  replays the run (the same drawn parameters and seed): ``escort-robot sim --scenario
  FILE --check`` exits 1 while an invariant is broken, so a fix turns it into a
  regression test.

Runs are independent and deterministic: with ``jobs`` > 1 they run in worker processes
(spawned), each giving the same result as in turn; and an interrupted fuzz can be
resumed (``resume``, sim.fuzz_resume): the runs fuzz.json holds are kept, the missing
ones run.
"""

from __future__ import annotations

import json
import logging
import math
import os
import statistics
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import yaml

from escort_robot.shipped import resolve_model
from escort_robot.sim.code_fingerprint import code_fingerprint
from escort_robot.sim.fuzz_draw import draw_scenario
from escort_robot.sim.fuzz_resume import (
    FUZZ_JSON,
    Previous,
    escortee_brief,
    load_previous,
    refuse_overwrite,
)
from escort_robot.sim.invariants import INVARIANTS, check
from escort_robot.sim.scenario import Scenario
from escort_robot.sim.sim_report import gap_error, json_default

MAX_ESCORTS = 10_000


@dataclass(frozen=True)
class FuzzSpec:
    """One escort for a worker (picklable)."""

    seed: int
    index: int
    perception: str = "oracle"  # oracle | network
    model: Path | None = None


def scenario_yaml(scenario: Scenario) -> str:
    """A scenario file (YAML) that loads back to ``scenario`` (only non-defaults)."""
    body = scenario.model_dump(mode="json", exclude_defaults=True)
    head = (
        f"# {scenario.description}\n"
        f"# Replay: escort-robot sim --scenario THIS_FILE --check (exit 1: an invariant broke)\n"
    )
    return head + yaml.safe_dump(body, sort_keys=False)


def run_escort(spec: FuzzSpec) -> dict[str, Any]:
    """Draw escort ``spec.index`` and run it; its row of fuzz.json (with the scenario)."""
    from escort_robot.sim.closed_loop import run_scenario

    scenario = draw_scenario(spec.seed, spec.index)
    perception = None
    if spec.perception == "network":
        from escort_robot.sim.network_perception import load_network_perception

        # NetworkPerceptionError (no model, bad venue) reaches the command, which says it
        perception = load_network_perception(spec.model, scenario.venue)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    control_log = logging.getLogger("escort_robot")
    level = control_log.level
    control_log.setLevel(logging.WARNING)  # a transition line per tick would drown the bar
    try:
        run = run_scenario(scenario, perception=perception)
    finally:
        control_log.setLevel(level)
    wall_s, cpu_s = time.perf_counter() - wall0, time.process_time() - cpu0
    verdicts = check(run)
    sim_s = run.ticks[-1].stamp_s if run.ticks else 0.0
    return {
        "index": spec.index,
        "name": scenario.name,
        "venue": scenario.venue,
        "outcome": run.outcome,
        "sim_s": sim_s,
        "wall_s": wall_s,
        "cpu_s": cpu_s,
        "realtime_factor": sim_s / wall_s if wall_s > 0 else None,
        "escortee": escortee_brief(scenario),
        "violations": [v.name for v in verdicts if not v.ok],
        "verdicts": [v.to_json() for v in verdicts],
        # estimate.gap_m - the true gap over the seen ticks (None: never seen)
        "gap_error_m": _finite_or_none(gap_error(run)),
        "scenario": scenario_yaml(scenario),
    }


def _finite_or_none(values: dict[str, float | int]) -> dict[str, float | int | None]:
    """JSON has no NaN: a figure without ticks is None."""
    return {k: v if math.isfinite(v) else None for k, v in values.items()}


def gap_errors(rows: list[dict[str, Any]]) -> dict[str, float | int | None]:
    """Over the runs that saw the escortee: how many, the median of their median gap
    errors and of their 95th percentiles (m); None where no run has one."""
    seen = [
        r["gap_error_m"]
        for r in rows
        if isinstance(r.get("gap_error_m"), dict) and r["gap_error_m"].get("ticks")
    ]
    medians = [g["median"] for g in seen if g.get("median") is not None]
    p95s = [g["p95_abs"] for g in seen if g.get("p95_abs") is not None]
    return {
        "runs": len(seen),
        "median_of_medians": float(statistics.median(medians)) if medians else None,
        "median_of_p95_abs": float(statistics.median(p95s)) if p95s else None,
    }


def check_draw(n: int, seed: int, jobs: int, option: str, most: int) -> None:
    """ValueError, one line naming the option, for a number of drawn escorts (``option``,
    at most ``most``), a seed or a number of jobs out of range: the fuzz's and the
    closed-loop calibration's (sim.loop_calibration)."""
    if not 1 <= n <= most:
        raise ValueError(f"{option} {n}: must be in [1, {most}]")
    if seed < 0:
        raise ValueError(f"--seed {seed}: must be >= 0")
    if jobs < 1:
        raise ValueError(f"--jobs {jobs}: must be >= 1")


def failed_row(spec: FuzzSpec, error: BaseException) -> dict[str, Any]:
    """A run that raised: a result of the fuzz (counted as a violation of everything)."""
    scenario = draw_scenario(spec.seed, spec.index)
    return {
        "index": spec.index,
        "name": scenario.name,
        "venue": scenario.venue,
        "outcome": "error",
        "error": f"{type(error).__name__}: {error}",
        "violations": ["error"],
        "verdicts": [],
        "scenario": scenario_yaml(scenario),
    }


def fuzz(
    n: int,
    seed: int,
    *,
    perception: str = "oracle",
    model: Path | None = None,
    out: Path | None = None,
    jobs: int = 1,
    resume: bool = False,
    on_start: Callable[[Previous | None], None] | None = None,
    on_done: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Run escorts 0..n-1 of the fuzz with ``seed``; the fuzz.json record (also written
    to ``out`` with the violating scenarios). ``on_done(row)`` as each run finishes.

    ``resume``: continue the fuzz whose fuzz.json ``out`` holds (sim.fuzz_resume): its
    finished runs are kept, only the missing ones run. Without it an existing fuzz.json
    is not overwritten. Either way a ResumeError is raised before any run starts;
    ``on_start(previous)`` is called once the runs to do are known."""
    check_draw(n, seed, jobs, "--fuzz", MAX_ESCORTS)
    previous = None
    # Which code and model ran these escorts (sim.code_fingerprint): a resume checks it.
    fingerprint = code_fingerprint(resolve_model(model) if perception == "network" else None)
    if out is not None:
        if resume:
            previous = load_previous(
                out,
                n=n,
                seed=seed,
                perception=perception,
                model=model,
                draw=draw_scenario,
                fingerprint=fingerprint,
            )
        else:
            refuse_overwrite(out)
    rows: dict[int, dict[str, Any]] = {} if previous is None else dict(previous.rows)
    resumed = len(rows)
    earlier_wall_s = 0.0 if previous is None else previous.wall_s
    if out is not None and previous is not None:
        _restore_violation_files(out, seed, previous)
    specs = [FuzzSpec(seed, i, perception, model) for i in range(n) if i not in rows]
    if on_start is not None:
        on_start(previous)
    started = time.perf_counter()

    def record() -> dict[str, Any]:
        done = [rows[i] for i in sorted(rows)]
        by_invariant = Counter(v for r in done for v in r["violations"])
        finished = [r for r in done if r["outcome"] != "error"]
        sim_s = sum(r["sim_s"] for r in finished)
        cpu_s = sum(r["cpu_s"] for r in finished)
        return {
            "seed": seed,
            "escorts": n,
            "perception": perception,
            "model": None if model is None else str(model),
            "code_fingerprint": fingerprint,
            "jobs": jobs,
            "complete": len(done) == n,
            # Every session's: the earlier ones' (resumed) and this one's so far.
            "wall_s": earlier_wall_s + time.perf_counter() - started,
            "sim_s": sim_s,
            "cpu_s": cpu_s,
            "realtime_factor_per_core": sim_s / cpu_s if cpu_s > 0 else None,
            "resumed_runs": resumed,  # rows this session kept from the fuzz.json it resumed
            "violating_runs": sum(1 for r in done if r["violations"]),
            "violations_by_invariant": {k: by_invariant.get(k, 0) for k in (*INVARIANTS, "error")},
            "gap_error_m": gap_errors(done),
            "runs": [{k: v for k, v in r.items() if k != "scenario"} for r in done],
        }

    def finished(spec: FuzzSpec, row: dict[str, Any]) -> None:
        rows[spec.index] = row
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            scenario_file = out / "violations" / f"{row['name']}.yaml"
            if row["violations"]:
                scenario_file.parent.mkdir(exist_ok=True)
                scenario_file.write_text(row["scenario"])
            else:  # run again on resuming (it had raised) and kept every invariant now
                scenario_file.unlink(missing_ok=True)
            _write_atomically(out / FUZZ_JSON, json.dumps(record(), indent=2, default=json_default))
        if on_done is not None:
            on_done(row)

    if jobs == 1:
        for spec in specs:
            try:
                result = run_escort(spec)
            except Exception as exc:  # one broken run is a result, not the fuzz's end
                result = failed_row(spec, exc)
            finished(spec, result)
    elif specs:
        with ProcessPoolExecutor(
            max_workers=min(jobs, len(specs)),
            mp_context=get_context("spawn"),
            initializer=one_thread_worker,
        ) as pool:
            futures = {pool.submit(run_escort, spec): spec for spec in specs}
            for future in as_completed(futures):
                spec = futures[future]
                error = future.exception()
                finished(spec, failed_row(spec, error) if error is not None else future.result())
    if out is not None and not specs:  # all there already: the record, as complete
        _write_atomically(out / FUZZ_JSON, json.dumps(record(), indent=2, default=json_default))
    return record()


def _restore_violation_files(out: Path, seed: int, previous: Previous) -> None:
    """Each kept violating run's scenario file, drawn again where it is missing (the
    draw is deterministic, checked against the row by load_previous)."""
    for index, row in previous.rows.items():
        path = out / "violations" / f"{row['name']}.yaml"
        if row["violations"] and not path.exists():
            path.parent.mkdir(exist_ok=True)
            path.write_text(scenario_yaml(draw_scenario(seed, index)))


def _write_atomically(path: Path, text: str) -> None:
    """A fuzz killed while writing leaves the previous fuzz.json whole, not half of one."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def one_thread_worker() -> None:
    """Worker set-up: one OpenCV thread each, so the jobs share the cores; the worker
    ends with the fuzz (cores.die_with_parent)."""
    import cv2

    from escort_robot.cores import die_with_parent

    die_with_parent()
    cv2.setNumThreads(1)
