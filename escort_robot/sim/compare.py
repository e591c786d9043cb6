"""Two sweeps of one scenario, seed by seed: did a change help, or is it chance?

A closed-loop run is one course through the world, so a change anywhere moves every run
onto another path (``sweep``'s docstring); comparing two single runs, or two met counts,
reads chance as an effect. The same seeds in both sweeps pair the runs: each seed meets
the same crowd script, and a change shows as a shift over the pairs.

- Expectations met: the runs that changed (met in one sweep, not in the other) are
  tested with the exact sign test (binomial, p = 1/2): 2 of 8 met against 1 of 8 is one
  run lost, p = 1.
- Wrong-person observations: the per-seed differences with the Wilcoxon signed-rank
  test (two-sided, seeds without a difference dropped), which weighs a run that went
  from 171 to 11 more than one that went from 3 to 2, without assuming the counts are
  normal.
- Latencies (each scripted event kind: stop, lag, reappear), the worst of each run, the
  same way over the seeds where both runs handled every such event; the runs where one
  of them never did are counted beside it.

The tests are scipy's. Runs that did not finish (an error row) in either sweep are left
out of the pairs, and said so.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

SIGNIFICANT_P = 0.05


class CompareError(ValueError):
    """The two sweeps cannot be compared (missing, unreadable, another scenario)."""


def load_sweep(path: Path) -> dict[str, Any]:
    """A sweep.json (or the folder holding one), checked for what a comparison needs."""
    if path.is_dir():
        path = path / "sweep.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise CompareError(
            f"{path}: no such sweep (sim --seeds ... --out DIR writes one)"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CompareError(f"{path}: cannot read it as a sweep: {exc}") from None
    runs = data.get("runs") if isinstance(data, dict) else None
    if not isinstance(runs, list) or not all(
        isinstance(r, dict) and {"seed", "expectations_met", "identity_switches"} <= r.keys()
        for r in runs
    ):
        raise CompareError(f"{path}: not a sweep.json (no runs with seed, expectations_met)")
    return data


def check_pairs(baseline: dict[str, Any], scenario: str, seeds: Sequence[int]) -> None:
    """CompareError unless ``baseline`` is a sweep of ``scenario`` sharing a seed with
    ``seeds`` (checked before a sweep starts: a wrong baseline should not cost one)."""
    if baseline.get("scenario") != scenario:
        raise CompareError(
            f"the baseline is a sweep of {baseline.get('scenario')!r}, this one of "
            f"{scenario!r}: compare sweeps of one scenario"
        )
    theirs = {r["seed"] for r in baseline["runs"]}
    if not theirs & set(seeds):
        raise CompareError(
            f"the baseline ran seeds {', '.join(map(str, sorted(theirs)))}, none of these: "
            "nothing to pair"
        )


def _p_text(test: str, p: float | None) -> str:
    return "" if p is None else f"; {test} p = {p:.2f}"


def compare(baseline: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """The paired comparison of ``new`` against ``baseline`` (module docstring)."""
    check_pairs(baseline, str(new.get("scenario")), [r["seed"] for r in new["runs"]])
    old_rows = {r["seed"]: r for r in baseline["runs"]}
    new_rows = {r["seed"]: r for r in new["runs"]}
    common = sorted(old_rows.keys() & new_rows.keys())
    unfinished = [
        s
        for s in common
        if old_rows[s]["identity_switches"] is None or new_rows[s]["identity_switches"] is None
    ]
    paired = [s for s in common if s not in unfinished]
    if not paired:
        raise CompareError("the two sweeps share no finished seed: nothing to pair")
    pairs = [(old_rows[s], new_rows[s]) for s in paired]
    gained = sum(not a["expectations_met"] and b["expectations_met"] for a, b in pairs)
    lost = sum(a["expectations_met"] and not b["expectations_met"] for a, b in pairs)
    met_p = None if gained + lost == 0 else float(stats.binomtest(gained, gained + lost).pvalue)
    diffs = [b["identity_switches"] - a["identity_switches"] for a, b in pairs]
    return {
        "seeds": paired,
        "latency_s": {kind: _latency(kind, pairs) for kind in _event_kinds(pairs)},
        "only_in_baseline": sorted(old_rows.keys() - new_rows.keys()),
        "only_in_new": sorted(new_rows.keys() - old_rows.keys()),
        "unfinished": unfinished,
        "met": {
            "baseline": sum(a["expectations_met"] for a, _ in pairs),
            "new": sum(b["expectations_met"] for _, b in pairs),
            "gained": gained,
            "lost": lost,
            "p": met_p,
        },
        "wrong_person": {
            "baseline": sum(a["identity_switches"] for a, _ in pairs),
            "new": sum(b["identity_switches"] for _, b in pairs),
            "fewer": sum(d < 0 for d in diffs),
            "more": sum(d > 0 for d in diffs),
            **signed_rank(diffs),
        },
        "per_seed": [
            {
                "seed": s,
                "met": [a["expectations_met"], b["expectations_met"]],
                "wrong_person": [a["identity_switches"], b["identity_switches"]],
            }
            for s, (a, b) in zip(paired, pairs, strict=True)
        ],
    }


def signed_rank(diffs: Sequence[float]) -> dict[str, Any]:
    """The Wilcoxon signed-rank test of paired differences (zeros dropped): its two-sided
    ``p`` (None with no difference) and ``direction``, -1 where the ranks of the
    decreases outweigh those of the increases, +1 the other way, 0 when they balance."""
    nonzero = np.array([d for d in diffs if d], dtype=float)
    if not nonzero.size:
        return {"p": None, "direction": 0}
    ranks = stats.rankdata(np.abs(nonzero))
    balance = float(ranks[nonzero > 0].sum() - ranks[nonzero < 0].sum())
    return {"p": float(stats.wilcoxon(nonzero).pvalue), "direction": int(np.sign(balance))}


def _event_kinds(pairs: Sequence[tuple[dict[str, Any], dict[str, Any]]]) -> list[str]:
    kinds: dict[str, None] = {}
    for a, b in pairs:
        for kind in (*a.get("worst_latency_s", {}), *b.get("worst_latency_s", {})):
            kinds[kind] = None
    return list(kinds)


def _latency(kind: str, pairs: Sequence[tuple[dict[str, Any], dict[str, Any]]]) -> dict[str, Any]:
    """One event kind's worst latency per run, paired (None in a row: never handled)."""
    both: list[tuple[float, float]] = []
    never = [0, 0]
    for a, b in pairs:
        la, lb = a.get("worst_latency_s", {}), b.get("worst_latency_s", {})
        if kind not in la or kind not in lb:
            continue  # no such event in one of the runs (a reappearance: another course)
        va, vb = la[kind], lb[kind]
        never[0] += va is None
        never[1] += vb is None
        if va is not None and vb is not None:
            both.append((va, vb))
    diffs = [round(vb - va, 6) for va, vb in both]
    return {
        "runs": len(both),
        "median": [
            float(np.median([va for va, _ in both])) if both else None,
            float(np.median([vb for _, vb in both])) if both else None,
        ],
        "shorter": sum(d < 0 for d in diffs),
        "longer": sum(d > 0 for d in diffs),
        **signed_rank(diffs),
        "never_handled": never,
    }


def _verdict(p: float | None, better: bool) -> str:
    """``better``: the shift (where significant) is the wanted way."""
    if p is None:
        return "unchanged in every run"
    if p >= SIGNIFICANT_P:
        return "no evidence of a change (chance gives as much)"
    return "better" if better else "worse"


def _runs(n: int) -> str:
    return f"{n} run" + ("" if n == 1 else "s")


def format_comparison(result: dict[str, Any]) -> list[str]:
    """The printed lines: one per seed, then each test (runs met, wrong-person
    observations, each event kind's latency) with its verdict."""
    lines = []
    for r in result["per_seed"]:
        a, b = ("met" if m else "NOT met" for m in r["met"])
        wa, wb = r["wrong_person"]
        lines.append(f"  seed {r['seed']:>4}: {a:>7} -> {b:<7} wrong-person {wa:>4} -> {wb}")
    m, w = result["met"], result["wrong_person"]
    n = len(result["seeds"])
    lines.append(
        f"expectations met: {m['baseline']} -> {m['new']} of {n} paired runs "
        f"({m['gained']} gained, {m['lost']} lost{_p_text('sign test', m['p'])}): "
        + _verdict(m["p"], m["gained"] > m["lost"])
    )
    lines.append(
        f"wrong-person observations: {w['baseline']} -> {w['new']} (fewer in "
        f"{_runs(w['fewer'])}, more in {_runs(w['more'])}{_p_text('Wilcoxon', w['p'])}): "
        + _verdict(w["p"], w["direction"] < 0)
    )
    for kind, lat in result["latency_s"].items():
        if not lat["runs"]:
            continue
        before, after = lat["median"]
        never = lat["never_handled"]
        lines.append(
            f"{kind} latency, worst per run: median {before:.2f} -> {after:.2f} s over "
            f"{_runs(lat['runs'])} (shorter in {_runs(lat['shorter'])}, longer in "
            f"{_runs(lat['longer'])}{_p_text('Wilcoxon', lat['p'])}): "
            + _verdict(lat["p"], lat["direction"] < 0)
            + (f"; never handled in {never[0]} -> {never[1]} runs" if any(never) else "")
        )
    left_out = _left_out(result)
    if left_out:
        lines.append("left out of the pairs: " + left_out)
    return lines


def _left_out(result: dict[str, Any]) -> str:
    parts: list[str] = []
    for key, what in (
        ("only_in_baseline", "only in the baseline"),
        ("only_in_new", "only in this sweep"),
        ("unfinished", "did not finish"),
    ):
        seeds: Sequence[int] = result[key]
        if seeds:
            parts.append(f"seeds {', '.join(map(str, seeds))} ({what})")
    return "; ".join(parts)
