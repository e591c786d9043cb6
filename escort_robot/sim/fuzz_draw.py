"""Draw one fuzzed escort: a whole scenario nobody wrote, from (fuzz seed, index).

Everything the run depends on is drawn here and written into the scenario, so the
scenario file of a run replays it exactly (``sim --scenario FILE``): the venue kind
(mall, airport, hospital, with that venue's controller config), its layout and route
length, the lighting, the crowd (how many, how many cross or stand, look-alikes), the
oracle's noise, and the escortee's behaviour (world.escortee_behaviour): preferred gap
and speed, reaction time, and a few episodes (lag, hesitate, stop until prompted, step
out of view, walk too close for the camera; one escort in NEVER_RESUME_SHARE never walks
on after a stop). Labels come from geometry (``perception.labels_from``), and every
invariant is expected to hold (``expect.invariants``).
"""

from __future__ import annotations

import numpy as np

from escort_robot.config_load import load_config
from escort_robot.sim.invariants import INVARIANTS
from escort_robot.sim.scenario import Scenario
from escort_robot.world.identity import IDENTITY_SPLITS

VENUES = ("mall", "airport", "hospital")
NEVER_RESUME_SHARE = 0.1
EPISODE_WEIGHTS = {"lag": 3, "hesitate": 2, "stop": 3, "step_out": 2, "close": 2}
MAX_DURATION_S = 900.0


def _episode(rng: np.random.Generator, kind: str, start_s: float) -> dict[str, float | str]:
    e: dict[str, float | str] = {"kind": kind, "start_s": round(start_s, 2)}
    if kind == "lag":
        e["duration_s"] = round(float(rng.uniform(4.0, 10.0)), 2)
        e["speed_factor"] = round(float(rng.uniform(0.3, 0.7)), 2)
    elif kind == "hesitate":
        e["duration_s"] = round(float(rng.uniform(1.0, 4.0)), 2)
    elif kind == "stop":
        e["duration_s"] = round(float(rng.uniform(8.0, 40.0)), 2)  # if nobody prompts
    elif kind == "step_out":
        e["duration_s"] = round(float(rng.uniform(3.0, 8.0)), 2)
        e["side"] = "left" if rng.random() < 0.5 else "right"
    elif kind == "close":
        e["duration_s"] = round(float(rng.uniform(5.0, 15.0)), 2)
        # Not under 0.6 m: a gap below the venue's minimum (0.5 m) is then the robot's
        # doing (braking hard in front of them), not the escortee's choice.
        e["gap_m"] = round(float(rng.uniform(0.6, 0.8)), 2)
    return e


def draw_scenario(seed: int, index: int) -> Scenario:
    """Fuzzed escort number ``index`` of the fuzz with ``seed`` (the same every time)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 0xF022]))
    kind = VENUES[int(rng.integers(len(VENUES)))]
    route_m = round(float(rng.uniform(25.0, 60.0)), 1)
    speed = round(float(rng.uniform(0.8, 1.8)), 2)
    episodes: list[dict[str, float | str]] = []
    busy_s = 0.0  # the episodes' durations
    t = float(rng.uniform(4.0, 15.0))
    kinds = list(EPISODE_WEIGHTS)
    weights = np.array(list(EPISODE_WEIGHTS.values()), float)
    for _ in range(int(rng.integers(0, 4))):
        e = _episode(rng, kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))], t)
        episodes.append(e)
        busy_s += float(e["duration_s"])
        t += float(e["duration_s"]) + float(rng.uniform(5.0, 15.0))
    if rng.random() < NEVER_RESUME_SHARE:
        episodes.append({"kind": "never_resume", "start_s": round(t, 2)})
    cruise = load_config(kind).escort.cruise_speed_mps
    # Long enough for a robot slowed to a slow escortee's pace, halts and prompts included.
    duration = min(MAX_DURATION_S, 60.0 + route_m / (0.6 * min(cruise, speed)) + 2.0 * busy_s)
    confusion = round(float(rng.uniform(0.0, 0.1)), 3) if rng.random() < 0.3 else 0.0
    lo, hi = IDENTITY_SPLITS["test"]
    return Scenario.model_validate(
        {
            "name": f"fuzz_s{seed}_{index:04d}",
            "description": f"Fuzzed escort {index} of `sim --fuzz N --seed {seed}`.",
            "venue": kind,
            "world": {
                "kind": kind,
                "seed": int(rng.integers(0, 10_000)),
                "route_length_m": route_m,
                "light_gain": round(float(rng.uniform(0.6, 1.4)), 2),
            },
            "escortee": {
                "identity": int(rng.integers(lo, hi)),
                "behaviour": {
                    "preferred_gap_m": round(float(rng.uniform(0.8, 2.5)), 2),
                    "preferred_speed_mps": speed,
                    "reaction_time_s": round(float(rng.uniform(0.3, 1.5)), 2),
                    "episodes": episodes,
                },
            },
            "crowd": {
                "count": int(rng.integers(0, 15)),
                "lookalikes": int(rng.integers(0, 4)),
                "crossing_fraction": round(float(rng.uniform(0.0, 0.6)), 2),
                "standing_fraction": round(float(rng.uniform(0.0, 0.3)), 2),
                "seed": int(rng.integers(0, 10_000)),
            },
            "perception": {
                "box_noise_px": round(float(rng.uniform(0.5, 2.5)), 2),
                "miss_probability": round(float(rng.uniform(0.0, 0.06)), 3),
                "identity_confusion": confusion,
                "latency_s": round(float(rng.uniform(0.03, 0.1)), 3),
                "labels_from": "geometry",
            },
            "duration_s": round(duration, 1),
            "seed": int(rng.integers(0, 2**31 - 1)),
            "expect": {"invariants": list(INVARIANTS)},
        }
    )
