"""One scenario over many seeds: how often it meets its expectations.

A closed-loop run is one course through the world: change anything in perception and
the robot's path changes, and with it which passers-by and look-alikes it meets (the
demo's wrong-person observations with one network went 2 / 2 / 17 / 11 / 0 over crowd
seeds 11-15). A threshold tuned for a venue on one run is tuned on chance; a sweep
gives it a rate.

Each run re-seeds the scenario with one seed S: ``seed`` (perception noise, the
escortee's and the world's randomness) and ``crowd.seed`` (who is in the crowd and how
they walk) both become S; the venue layout, the route, the escortee's script and the
expectations stay the scenario's. ``--seeds 11-15`` on a scenario whose two seeds are
11 (the demo) reruns it exactly at 11.

Runs are independent and deterministic: run in worker processes (``jobs`` > 1), each
gives the same summary as in turn.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from escort_robot.sim.scenario import Scenario
from escort_robot.sim.sim_report import failed_text, json_default
from escort_robot.sim.wrong_person import add_kinds, by_kind, kinds_text

MAX_SEEDS = 1000


class SeedListError(ValueError):
    """A --seeds value that is not a list of seeds."""


def parse_seeds(text: str) -> list[int]:
    """'11-15', '3,7,9' or '1-3,10' -> seeds in the order given; no repeats."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise SeedListError(f"{text!r}: empty entry (write e.g. 11-15 or 3,7,9)")
        lo_text, dash, hi_text = part.partition("-")
        try:
            lo = int(lo_text)
            hi = int(hi_text) if dash else lo
        except ValueError:
            raise SeedListError(
                f"{text!r}: {part!r} is not a seed or a range A-B of seeds >= 0"
            ) from None
        if hi < lo:
            raise SeedListError(f"{text!r}: range {part!r} runs backwards")
        if hi - lo + 1 + len(seeds) > MAX_SEEDS:
            raise SeedListError(f"{text!r}: more than {MAX_SEEDS} seeds")
        seeds.extend(range(lo, hi + 1))
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise SeedListError(f"{text!r}: seed {repeated[0]} given twice")
    return seeds


@dataclass(frozen=True)
class RunSpec:
    """Everything one worker needs (picklable: no open models or files)."""

    scenario: Scenario
    seed: int
    venue: str | None = None
    perception: str = "oracle"  # oracle | network
    model: Path | None = None
    out: Path | None = None  # this run's folder for summary.json, commands.csv, timeline


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Run one re-seeded scenario; its summary (also written to ``spec.out``)."""
    from escort_robot.sim.closed_loop import run_scenario
    from escort_robot.sim.sim_report import sim_summary, write_outputs

    perception = None
    if spec.perception == "network":
        from escort_robot.sim.network_perception import load_network_perception

        perception = load_network_perception(spec.model, spec.venue or spec.scenario.venue)
    run = run_scenario(spec.scenario, venue=spec.venue, perception=perception, seed=spec.seed)
    return write_outputs(run, spec.out) if spec.out is not None else sim_summary(run)


def row(seed: int, summary: dict[str, Any]) -> dict[str, Any]:
    """What sweep.json and the table keep of one run."""
    latencies: dict[str, list[float | None]] = {}
    for e in summary["events"]:
        latencies.setdefault(e["event"], []).append(e["latency_s"])
    # Per event kind the longest latency; None when one of them was never handled.
    worst: dict[str, float | None] = {}
    for kind, values in latencies.items():
        handled = [v for v in values if v is not None]
        worst[kind] = max(handled) if len(handled) == len(values) else None
    return {
        "seed": seed,
        "outcome": summary["outcome"],
        "expectations_met": summary["expectations_met"],
        "failed_expectations": summary["failed_expectations"],
        "identity_switches": summary["identity_switches"],
        "wrong_person": by_kind(summary["wrong_person_episodes"]),
        "worst_latency_s": worst,
        "min_gap_m": summary["min_gap_m"],
        "duration_s": summary["duration_s"],
    }


def sweep(
    scenario: Scenario,
    seeds: Sequence[int],
    *,
    venue: str | None = None,
    perception: str = "oracle",
    model: Path | None = None,
    out: Path | None = None,
    jobs: int = 1,
    on_done: Callable[[dict[str, Any], int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``scenario`` once per seed; rows in seed order. ``out``: each run's outputs in
    ``out/seed_S/`` and every row in ``out/sweep.json``. ``on_done(row, done, total)``
    is called as each run finishes (in finishing order)."""
    if jobs < 1:
        raise ValueError(f"jobs = {jobs}: must be >= 1")
    if not seeds:
        raise SeedListError("no seeds")
    specs = [
        RunSpec(
            scenario,
            s,
            venue,
            perception,
            model,
            None if out is None else out / f"seed_{s}",
        )
        for s in seeds
    ]
    rows: dict[int, dict[str, Any]] = {}

    def save() -> None:
        # After every run: an interrupted or failing sweep keeps what it has measured.
        if out is None:
            return
        out.mkdir(parents=True, exist_ok=True)
        done = [rows[s] for s in seeds if s in rows]
        record = {
            "scenario": scenario.name,
            "perception": perception,
            "model": None if model is None else str(model),
            "venue": venue or scenario.venue,
            "seeds": list(seeds),
            "complete": len(done) == len(seeds),
            "met": sum(r["expectations_met"] for r in done),
            "wrong_person": wrong_person_total(done),
            "runs": done,
        }
        (out / "sweep.json").write_text(json.dumps(record, indent=2, default=json_default))

    def finished(seed: int, summary: dict[str, Any] | BaseException) -> None:
        rows[seed] = (
            failed_row(seed, summary) if isinstance(summary, BaseException) else row(seed, summary)
        )
        save()
        if on_done is not None:
            on_done(rows[seed], len(rows), len(specs))

    if jobs == 1:
        for spec in specs:
            try:
                result: dict[str, Any] | BaseException = run_one(spec)
            except Exception as exc:  # one broken run is a result, not the sweep's end
                result = exc
            finished(spec.seed, result)
    else:
        # spawn: a fresh interpreter per worker (no forked torch or OpenCV thread state).
        with ProcessPoolExecutor(
            max_workers=min(jobs, len(specs)),
            mp_context=get_context("spawn"),
            initializer=_single_threaded,
        ) as pool:
            futures = {pool.submit(run_one, spec): spec.seed for spec in specs}
            for future in as_completed(futures):
                error = future.exception()
                finished(futures[future], error if error is not None else future.result())
    return [rows[s] for s in seeds]


def wrong_person_total(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Accepted wrong-person observations over the runs that finished, and by kind."""
    finished = [r for r in rows if r["identity_switches"] is not None]
    return {
        "observations": sum(r["identity_switches"] for r in finished),
        "by_kind": add_kinds(r["wrong_person"] for r in finished),
    }


def format_total(rows: Sequence[dict[str, Any]]) -> str:
    """``wrong-person observations accepted: 223 in 8 runs (look-alike 150, ...)``."""
    total = wrong_person_total(rows)
    kinds = kinds_text(total["by_kind"])
    finished = sum(r["identity_switches"] is not None for r in rows)
    runs = f"{finished} run" + ("" if finished == 1 else "s")
    return f"wrong-person observations accepted: {total['observations']} in {runs}" + (
        f" ({kinds})" if kinds else ""
    )


def failed_row(seed: int, error: BaseException) -> dict[str, Any]:
    """The row of a run that raised instead of finishing."""
    message = f"{type(error).__name__}: {error}"
    return {
        "seed": seed,
        "outcome": "error",
        "expectations_met": False,
        "failed_expectations": [{"name": "run", "expected": "to finish", "actual": message}],
        "identity_switches": None,
        "wrong_person": {},
        "worst_latency_s": {},
        "min_gap_m": None,
        "duration_s": None,
    }


def _single_threaded() -> None:
    """Worker set-up: one torch / OpenCV thread each, so jobs share the cores; the worker
    ends with the sweep (cores.die_with_parent)."""
    import cv2
    import torch

    from escort_robot.cores import die_with_parent

    die_with_parent()

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def format_row(r: dict[str, Any]) -> str:
    """One line of the sweep's table."""
    lat = ", ".join(
        f"{k} {'never' if v is None else f'{v:.2f} s'}" for k, v in r["worst_latency_s"].items()
    )
    failed = "; ".join(failed_text(f) for f in r["failed_expectations"])
    met = "met" if r["expectations_met"] else "NOT met"
    if r["outcome"] == "error":
        return f"seed {r['seed']:>4}: {'error':<10} {met:<7} ({failed})"
    kinds = kinds_text(r["wrong_person"])
    return (
        f"seed {r['seed']:>4}: {r['outcome']:<10} {met:<7} identity switches "
        f"{r['identity_switches']:>3}" + (f" ({kinds})" if kinds else "") + "; "
        f"min gap {r['min_gap_m']:.2f} m"
        + (f"; worst {lat}" if lat else "")
        + (f"  ({failed})" if failed else "")
    )
