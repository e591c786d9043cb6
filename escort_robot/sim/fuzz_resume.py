"""`sim --fuzz N --resume`: continue a fuzz from the fuzz.json it left in ``--out``.

A fuzz of 100 network escorts takes longer than a session may run, and fuzz.json is
rewritten after every run, so an interrupted fuzz holds the rows it finished. Resuming
keeps those rows (and their violations/NAME.yaml) and runs only the missing indices:
escort i of seed S is drawn from (S, i) alone (sim.fuzz_draw), so a run is the same
whichever session runs it, and the union is the fuzz an uninterrupted run gives.

What is checked before anything runs (a ResumeError, one line, names the file and what
is wrong; the command exits 2 and the file is left as it is):

- without ``--resume``, an existing fuzz.json is never overwritten: the user is told to
  resume it or to give a new ``--out``;
- the file must be a fuzz record (JSON, seed, escorts, perception, model, runs with an
  index in [0, N) each, at most once, and the totals a row adds up);
- it must be a fuzz of the same seed, N, perception and model (a union of two different
  fuzzes would count nothing);
- each kept row must be the escort this code draws at its index (name, venue, the
  escortee in brief): a draw changed since is another fuzz;
- it must have been written by this code and model (``code_fingerprint``, from
  sim.code_fingerprint): rows of another controller, world or model and new ones would
  not be one fuzz. A fuzz.json from before the fingerprint was recorded cannot say; it
  resumes, and the command says so.

Rows whose run raised (outcome ``error``, e.g. a worker killed under the fuzz) are run
again; the others are kept. Only today's keys are read, so a fuzz.json written before
``--resume`` existed resumes too.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from escort_robot.sim.scenario import Scenario

FUZZ_JSON = "fuzz.json"
_FINISHED_KEYS = ("sim_s", "cpu_s")  # what the totals add up over the finished rows


class ResumeError(ValueError):
    """An existing fuzz.json cannot be continued (or must not be overwritten)."""


@dataclass(frozen=True)
class Previous:
    """What a resumed fuzz keeps from the fuzz.json it continues."""

    rows: dict[int, dict[str, Any]]  # index -> row, runs that finished (no error rows)
    wall_s: float  # the wall time the earlier sessions spent
    error_rows: int  # rows that raised: run again
    code_unknown: bool = False  # written before fuzz.json recorded its code_fingerprint


def refuse_overwrite(out: Path) -> None:
    """ResumeError when ``out`` already holds a fuzz.json (a fuzz without --resume)."""
    path = out / FUZZ_JSON
    if path.exists():
        raise ResumeError(
            f"{path} exists: give --resume to continue that fuzz (same --fuzz, --seed, "
            "--perception, --model), or a new --out; it is not overwritten"
        )


def load_previous(
    out: Path,
    *,
    n: int,
    seed: int,
    perception: str,
    model: Path | None,
    draw: Callable[[int, int], Scenario],
    fingerprint: str | None = None,
) -> Previous | None:
    """The fuzz.json in ``out`` checked against this fuzz, or None when there is none.
    ``fingerprint``: this code's (and model's) code_fingerprint; None skips the check."""
    path = out / FUZZ_JSON
    if not path.exists():
        return None
    data = _read(path)
    _check_same_fuzz(path, data, n=n, seed=seed, perception=perception, model=model)
    theirs = data.get("code_fingerprint")
    if fingerprint is not None and theirs is not None and theirs != fingerprint:
        raise ResumeError(
            f"{path} was written by other code or another model (code_fingerprint "
            f"{theirs!r}, this one's {fingerprint!r}): its runs and new ones would not be "
            "one fuzz; give a new --out"
        )
    rows: dict[int, dict[str, Any]] = {}
    errors = 0
    seen: set[int] = set()
    for k, row in enumerate(data["runs"]):
        index = _row_index(path, k, row, n)
        if index in seen:
            raise ResumeError(f"{path}: runs[{k}]: index {index} appears twice")
        seen.add(index)
        if row.get("outcome") == "error":
            errors += 1
            continue
        _check_row(path, k, row)
        _check_drawn_alike(path, row, draw(seed, index))
        rows[index] = row
    wall_s = data.get("wall_s", 0.0)
    if not _is_number(wall_s) or wall_s < 0:
        raise ResumeError(f"{path}: wall_s is {wall_s!r}: must be a number >= 0")
    return Previous(rows=rows, wall_s=float(wall_s), error_rows=errors, code_unknown=theirs is None)


def _read(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResumeError(
            f"{path}: cannot read it as a fuzz record ({exc}); it is left as it is: move "
            "it away or give a new --out"
        ) from None
    if not isinstance(data, dict):
        raise ResumeError(f"{path}: not a fuzz record (a JSON {type(data).__name__})")
    missing = [k for k in ("seed", "escorts", "perception", "model", "runs") if k not in data]
    if missing:
        raise ResumeError(f"{path}: not a fuzz record: no {', '.join(missing)}")
    if not isinstance(data["runs"], list):
        raise ResumeError(f"{path}: runs is a {type(data['runs']).__name__}: must be a list")
    return data


def _check_same_fuzz(
    path: Path,
    data: dict[str, Any],
    *,
    n: int,
    seed: int,
    perception: str,
    model: Path | None,
) -> None:
    theirs_model = data["model"]
    differences = []
    if data["seed"] != seed:
        differences.append(f"seed {data['seed']!r}, not {seed} (--seed)")
    if data["escorts"] != n:
        differences.append(f"{data['escorts']!r} escorts, not {n} (--fuzz)")
    if data["perception"] != perception:
        differences.append(f"perception {data['perception']!r}, not {perception!r}")
    if not _same_model(theirs_model, model):
        ours = None if model is None else str(model)
        differences.append(f"model {theirs_model!r}, not {ours!r} (--model)")
    if differences:
        raise ResumeError(
            f"{path} is another fuzz: {'; '.join(differences)}: resume it with the same "
            "options, or give a new --out"
        )


def _same_model(theirs: object, ours: Path | None) -> bool:
    if theirs is None or ours is None:
        return theirs is None and ours is None
    return isinstance(theirs, str) and Path(theirs).resolve() == ours.resolve()


def _row_index(path: Path, k: int, row: object, n: int) -> int:
    if not isinstance(row, dict):
        raise ResumeError(f"{path}: runs[{k}] is a {type(row).__name__}: must be an object")
    index = row.get("index")
    if not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < n:
        raise ResumeError(f"{path}: runs[{k}]: index {index!r}: must be an integer in [0, {n})")
    return index


def _check_row(path: Path, k: int, row: dict[str, Any]) -> None:
    for key in _FINISHED_KEYS:
        if not _is_number(row.get(key)):
            raise ResumeError(f"{path}: runs[{k}]: {key} is {row.get(key)!r}: must be a number")
    violations = row.get("violations")
    if not isinstance(violations, list) or not all(isinstance(v, str) for v in violations):
        raise ResumeError(
            f"{path}: runs[{k}]: violations is {violations!r}: must be a list of invariant names"
        )
    if not isinstance(row.get("name"), str):
        raise ResumeError(f"{path}: runs[{k}]: name is {row.get('name')!r}: must be a string")


def _check_drawn_alike(path: Path, row: dict[str, Any], drawn: Scenario) -> None:
    """The row is the escort this code draws at its index (else the draw has changed)."""
    b = drawn.escortee.behaviour
    assert b is not None  # a drawn escort reacts
    ours = {
        "name": drawn.name,
        "venue": drawn.venue,
        "escortee": escortee_brief(drawn),
    }
    for key, value in ours.items():
        if row.get(key) != value:
            raise ResumeError(
                f"{path}: run {row['index']} ({row.get('name')}) has {key} {row.get(key)!r}, "
                f"but this code draws {value!r} there: the draw changed since, so this is "
                "another fuzz; give a new --out"
            )


def escortee_brief(scenario: Scenario) -> dict[str, Any]:
    """The escortee's behaviour in brief, as a fuzz.json row holds it."""
    b = scenario.escortee.behaviour
    assert b is not None
    return {
        "preferred_gap_m": b.preferred_gap_m,
        "preferred_speed_mps": b.preferred_speed_mps,
        "reaction_time_s": b.reaction_time_s,
        "episodes": [e.kind for e in b.episodes],
    }


def _is_number(value: object) -> bool:
    return (
        isinstance(value, int | float)
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )
