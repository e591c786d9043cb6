"""Which action filter? Detection delay against spurious transitions on scripted streams.

    python -m escort_robot.studies.action_filter [--streams 25] [--seed 0] [--json PATH]

Streams are 30 fps sequences of network outputs with a known truth. A script walks
following -> lagging -> stopping -> following (segments of 3-5 s). The simulated
classifier (:class:`ClassifierModel`) puts a mean logit ``logit_gap`` on the true
class, moves from the old class to the new over ``ramp_frames`` after a true change
(its 2 s window fills with the new behaviour), and adds AR(1) logit noise
(``noise_rho``, ``noise_sigma``), which on its own produces wrong runs of a few
frames. Scenarios add:

    clean     nothing more
    flips     isolated single frames, confidently wrong (0.9 on a wrong class), ~1/s
    bursts    runs of 2-5 confidently wrong frames, ~1 per 2 s
    dropouts  runs of 5-45 frames with no output (None), ~1 per 2 s, anywhere

Metrics, per filter and scenario, summed over streams:
    delay     time from a true change to the first frame the filtered action equals
              the new class (mean and max over matched changes)
    missed    true changes never matched before the next change
    spurious  filtered switches to an action other than the truth at that frame
    halts     runs of smoothed P(stopping) >= 0.6 lasting >= 0.5 s that begin while the
              truth is not stopping: false halts of the behaviours' stop detection
    halt / resume delay
              time from a true stop (resumption) to the end of the first 0.5 s run of
              P(stopping) >= 0.6 (P(following) + P(lagging) >= 0.6): when the state
              machine with default StopDetectionConfig would halt (resume)
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from escort_robot.tracking.action_filter import (
    FRAME_PERIOD_S,
    ActionFilter,
    EmaActionFilter,
    HmmActionFilter,
)
from escort_robot.types import N_ACTIONS, Action

WRONG_PROB = 0.9  # a confidently wrong frame
STOP_PROBABILITY = 0.6  # StopDetectionConfig defaults, for the halts metric
STOP_HOLD_S = 0.5
SCENARIOS = ("clean", "flips", "bursts", "dropouts")

IntArray = NDArray[np.int64]
Stream = list[tuple[float, float, float] | None]


@dataclass(frozen=True)
class ClassifierModel:
    """The simulated network's output statistics."""

    logit_gap: float = 2.0  # true-class mean logit above the others
    ramp_frames: int = 15  # the output moves to a new class over 0.5 s
    noise_rho: float = 0.7  # frame-to-frame correlation of the logit noise
    noise_sigma: float = 1.0  # its stationary std


@dataclass(frozen=True)
class Scripted:
    truth: IntArray  # (T,) true action per frame
    probs: Stream  # (T,) network output per frame, None where absent
    changes: tuple[int, ...]  # frames where the truth changes


def _script(rng: np.random.Generator) -> IntArray:
    order = (Action.FOLLOWING, Action.LAGGING, Action.STOPPING, Action.FOLLOWING)
    parts = [np.full(int(rng.uniform(3.0, 5.0) * 30), int(a), dtype=np.int64) for a in order]
    return np.concatenate(parts)


def _classifier(
    truth: IntArray, model: ClassifierModel, rng: np.random.Generator
) -> NDArray[np.float64]:
    """(T, 3) softmax outputs of the simulated network."""
    n = len(truth)
    mean = np.zeros((n, N_ACTIONS))
    prev = int(truth[0])
    ramp, gap, rho, sigma = model.ramp_frames, model.logit_gap, model.noise_rho, model.noise_sigma
    since = ramp
    for t in range(n):
        if t > 0 and truth[t] != truth[t - 1]:
            prev, since = int(truth[t - 1]), 0
        s = min(since / max(ramp, 1), 1.0)
        mean[t, prev] += (1.0 - s) * gap
        mean[t, int(truth[t])] += s * gap
        since += 1
    noise = np.zeros((n, N_ACTIONS))
    e = rng.normal(0.0, sigma, N_ACTIONS)
    for t in range(n):
        e = rho * e + math.sqrt(1.0 - rho**2) * rng.normal(0.0, sigma, N_ACTIONS)
        noise[t] = e
    logits = mean + noise
    z = np.exp(logits - logits.max(axis=1, keepdims=True))
    return np.asarray(z / z.sum(axis=1, keepdims=True), dtype=float)


def _wrong(true_class: int, rng: np.random.Generator) -> tuple[float, float, float]:
    k = int(rng.choice([c for c in range(N_ACTIONS) if c != true_class]))
    p = [(1.0 - WRONG_PROB) / 2.0] * N_ACTIONS
    p[k] = WRONG_PROB
    return p[0], p[1], p[2]


def _far_from_changes(t: int, changes: tuple[int, ...], margin: int) -> bool:
    return all(abs(t - c) > margin for c in changes)


def make_stream(
    scenario: str, rng: np.random.Generator, model: ClassifierModel | None = None
) -> Scripted:
    """One scripted stream of ``scenario`` (see the module docstring)."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {SCENARIOS}")
    truth = _script(rng)
    changes = tuple(int(t) for t in np.flatnonzero(np.diff(truth)) + 1)
    out = _classifier(truth, model or ClassifierModel(), rng)
    probs: Stream = [(float(p[0]), float(p[1]), float(p[2])) for p in out]
    n = len(truth)
    if scenario == "flips":
        for t in range(n):
            if rng.random() < 1.0 / 30.0 and _far_from_changes(t, changes, 30):
                probs[t] = _wrong(int(truth[t]), rng)
    elif scenario == "bursts":
        t = int(rng.integers(15, 60))
        while t < n:
            length = int(rng.integers(2, 6))
            if _far_from_changes(t, changes, 30 + length):
                wrong = _wrong(int(truth[t]), rng)
                for k in range(t, min(t + length, n)):
                    probs[k] = wrong
            t += int(rng.integers(40, 80))
    elif scenario == "dropouts":
        t = int(rng.integers(15, 60))
        while t < n:
            for k in range(t, min(t + int(rng.integers(5, 46)), n)):
                probs[k] = None
            t += int(rng.integers(40, 80))
    return Scripted(truth, probs, changes)


@dataclass
class Score:
    delays_s: list[float]
    missed: int = 0
    spurious: int = 0
    halts: int = 0
    frames: int = 0
    halt_delays_s: list[float] = field(default_factory=list)
    resume_delays_s: list[float] = field(default_factory=list)

    def add(self, other: Score) -> None:
        self.delays_s += other.delays_s
        self.missed += other.missed
        self.spurious += other.spurious
        self.halts += other.halts
        self.frames += other.frames
        self.halt_delays_s += other.halt_delays_s
        self.resume_delays_s += other.resume_delays_s


def run_filter(filt: ActionFilter, stream: Scripted) -> Score:
    """Feed ``stream`` frame by frame (dt = 1/30 s, None passed through) and score it."""
    filt.reset()
    actions = np.zeros(len(stream.truth), dtype=np.int64)
    p_stop = np.zeros(len(stream.truth))
    for t, probs in enumerate(stream.probs):
        filt.update(probs, FRAME_PERIOD_S)
        actions[t] = int(filt.action)
        p_stop[t] = filt.probs[Action.STOPPING]
    truth = stream.truth
    score = Score(delays_s=[], frames=len(truth))
    switches = np.flatnonzero(np.diff(actions)) + 1
    score.spurious = int(sum(actions[s] != truth[s] for s in switches))
    ends = (*stream.changes[1:], len(truth))
    for start, end in zip(stream.changes, ends, strict=True):
        hit = np.flatnonzero(actions[start:end] == truth[start])
        if len(hit) == 0:
            score.missed += 1
        else:
            score.delays_s.append(float(hit[0]) * FRAME_PERIOD_S)
    score.halts = _spurious_halts(p_stop, truth)
    hold = round(STOP_HOLD_S / FRAME_PERIOD_S)
    for start, end in zip(stream.changes, ends, strict=True):
        if truth[start] == Action.STOPPING:
            held = _first_held(p_stop[start:end] >= STOP_PROBABILITY, hold)
            score.halt_delays_s.append(held * FRAME_PERIOD_S)
        elif truth[start - 1] == Action.STOPPING:
            held = _first_held(1.0 - p_stop[start:end] >= STOP_PROBABILITY, hold)
            score.resume_delays_s.append(held * FRAME_PERIOD_S)
    return score


def _first_held(condition: NDArray[np.bool_], hold: int) -> float:
    """Frames until ``condition`` has held for ``hold`` frames in a row (inf: never)."""
    run = 0
    for t, c in enumerate(condition):
        run = run + 1 if c else 0
        if run >= hold:
            return float(t + 1)
    return math.inf


def _spurious_halts(p_stop: NDArray[np.float64], truth: IntArray) -> int:
    """Runs of P(stop) >= 0.6 that begin while the truth is not stopping and hold 0.5 s.

    A run that begins during a stop and outlasts it is the filter's delay, not a halt.
    """
    hold = round(STOP_HOLD_S / FRAME_PERIOD_S)
    halts, run, valid = 0, 0, False
    for p, c in zip(p_stop, truth, strict=True):
        if p < STOP_PROBABILITY or (valid and c == Action.STOPPING):
            run, valid = 0, False
            continue
        if run == 0:
            valid = c != Action.STOPPING
        run += 1
        if valid and run == hold:
            halts += 1
    return halts


@dataclass(frozen=True)
class Candidate:
    name: str
    make: Callable[[], ActionFilter]


def candidates() -> list[Candidate]:
    out = [Candidate("raw argmax", partial(EmaActionFilter, 1.0, 0.0))]
    for alpha in (0.1, 0.2, 0.3):
        for h in (0.0, 0.15, 0.3):
            out.append(Candidate(f"ema a={alpha} h={h}", partial(EmaActionFilter, alpha, h)))
    for stay in (0.95, 0.97, 0.99):
        for h in (0.15, 0.3):
            for k in (1.0, 0.5, 0.25, 0.15):
                make = partial(HmmActionFilter, stay, h, evidence_exponent=k)
                out.append(Candidate(f"hmm p={stay} h={h} k={k}", make))
    return out


@dataclass(frozen=True)
class Row:
    name: str
    scenario: str
    mean_delay_s: float
    max_delay_s: float
    missed: int
    spurious: int
    spurious_per_min: float
    halts: int
    mean_halt_delay_s: float
    mean_resume_delay_s: float
    missed_halts: int  # true stops / resumptions never acted on before the next change
    frames: int


def study(
    n_streams: int,
    seed: int,
    chosen: list[Candidate] | None = None,
    model: ClassifierModel | None = None,
) -> tuple[list[Row], dict[str, float]]:
    """Every candidate on the same streams; returns rows and the raw classifier accuracy."""
    rng = np.random.default_rng(seed)
    streams = {s: [make_stream(s, rng, model) for _ in range(n_streams)] for s in SCENARIOS}
    rows = []
    for cand in chosen or candidates():
        filt = cand.make()
        for scenario, batch in streams.items():
            total = Score(delays_s=[])
            for stream in batch:
                total.add(run_filter(filt, stream))
            minutes = total.frames * FRAME_PERIOD_S / 60.0
            rows.append(
                Row(
                    name=cand.name,
                    scenario=scenario,
                    mean_delay_s=float(np.mean(total.delays_s)) if total.delays_s else math.nan,
                    max_delay_s=float(np.max(total.delays_s)) if total.delays_s else math.nan,
                    missed=total.missed,
                    spurious=total.spurious,
                    spurious_per_min=total.spurious / minutes,
                    halts=total.halts,
                    mean_halt_delay_s=_mean(total.halt_delays_s),
                    mean_resume_delay_s=_mean(total.resume_delays_s),
                    missed_halts=sum(
                        not math.isfinite(d) for d in total.halt_delays_s + total.resume_delays_s
                    ),
                    frames=total.frames,
                )
            )
    return rows, _raw_accuracy(streams)


def _mean(values: list[float]) -> float:
    """Mean of the finite values (inf marks a halt that never came); nan when none."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def _raw_accuracy(streams: dict[str, list[Scripted]]) -> dict[str, float]:
    acc = {}
    for scenario, batch in streams.items():
        right = total = 0
        for s in batch:
            for p, c in zip(s.probs, s.truth, strict=True):
                if p is not None:
                    right += int(np.argmax(p) == c)
                    total += 1
        acc[scenario] = right / max(total, 1)
    return acc


def summarise(rows: list[Row]) -> list[dict[str, float | str | int]]:
    """One line per candidate: delay on clean streams, spurious/halts/missed over all."""
    by_name: dict[str, list[Row]] = {}
    for r in rows:
        by_name.setdefault(r.name, []).append(r)
    out: list[dict[str, float | str | int]] = []
    for name, rs in by_name.items():
        clean = next(r for r in rs if r.scenario == "clean")
        line: dict[str, float | str | int] = {
            "filter": name,
            "clean_mean_delay_s": clean.mean_delay_s,
            "clean_max_delay_s": clean.max_delay_s,
            "missed": sum(r.missed for r in rs),
            "halts": sum(r.halts for r in rs),
            "clean_halt_delay_s": clean.mean_halt_delay_s,
            "clean_resume_delay_s": clean.mean_resume_delay_s,
            "missed_halts": sum(r.missed_halts for r in rs),
        }
        for r in rs:
            line[f"spurious_{r.scenario}"] = r.spurious
        out.append(line)
    return out


def format_table(summary: list[dict[str, float | str | int]]) -> str:
    cols = ["filter", "clean_mean_delay_s", "clean_max_delay_s", "missed"]
    cols += [f"spurious_{s}" for s in SCENARIOS]
    cols += ["halts", "clean_halt_delay_s", "clean_resume_delay_s", "missed_halts"]
    head = ["filter", "delay mean s", "delay max s", "missed"]
    head += [f"spur. {s}" for s in SCENARIOS]
    head += ["false halts", "halt after s", "resume after s", "halts missed"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for line in summary:
        cells = [f"{line[c]:.2f}" if isinstance(line[c], float) else str(line[c]) for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else "")
    parser.add_argument("--streams", type=int, default=25, help="streams per scenario")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=Path("docs/tracking_study.json"))
    parser.add_argument(
        "--noise-rho", type=float, nargs="+", default=[0.7, 0.9], help="one study per value"
    )
    parser.add_argument("--noise-sigma", type=float, default=ClassifierModel.noise_sigma)
    args = parser.parse_args(argv)
    if args.streams < 1:
        parser.error(f"--streams must be >= 1, got {args.streams}")
    if not all(0.0 <= r < 1.0 for r in args.noise_rho):
        parser.error(f"--noise-rho values must be in [0, 1), got {args.noise_rho}")
    if not args.noise_sigma >= 0.0:
        parser.error(f"--noise-sigma must be >= 0, got {args.noise_sigma}")
    studies = []
    for rho in args.noise_rho:
        model = ClassifierModel(noise_rho=rho, noise_sigma=args.noise_sigma)
        rows, accuracy = study(args.streams, args.seed, model=model)
        summary = summarise(rows)
        minutes = sum(r.frames for r in rows if r.name == rows[0].name) * FRAME_PERIOD_S / 60
        print(f"\n## classifier {asdict(model)}: raw argmax accuracy {accuracy}")
        print(f"{args.streams} streams per scenario, {minutes:.1f} stream-minutes in all\n")
        print(format_table(summary))
        studies.append(
            {
                "classifier": asdict(model),
                "raw_accuracy": accuracy,
                "stream_minutes": minutes,
                "summary": summary,
                "rows": [asdict(r) for r in rows],
            }
        )
    args.json.parent.mkdir(parents=True, exist_ok=True)
    payload = {"streams_per_scenario": args.streams, "seed": args.seed, "studies": studies}
    args.json.write_text(json.dumps(_rounded(payload), indent=1) + "\n")
    print(f"\nwrote {args.json}")
    return 0


def _rounded(v: object) -> object:
    """Floats to 4 decimals for a readable JSON; inf/nan become strings (valid JSON)."""
    if isinstance(v, float):
        return round(v, 4) if math.isfinite(v) else str(v)
    if isinstance(v, dict):
        return {k: _rounded(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_rounded(x) for x in v]
    return v


if __name__ == "__main__":
    raise SystemExit(main())
