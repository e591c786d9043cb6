"""Scenario files: one escort in the synthetic world, with what must happen.

Schema (YAML, unknown keys are errors; see config/scenarios/*.yaml for examples)::

    name: stop_prompt_resume          # defaults to the file name
    description: free text
    venue: mall                       # controller venue config: name or path
    robot: diffbot                    # robot config: name or path (optional)
    world:
      kind: mall                      # mall | airport | hospital (the rendered venue)
      seed: 7                         # venue layout and route
      route_length_m: 60              # optional: cut the venue's route to this length
      light_gain: 1.0                 # optional: scale the venue's lighting (0.4-1.6)
    escortee:
      identity: 123456                # who the escortee is (any non-negative integer)
      follow_gap_m: 1.4               # their preferred gap while following
      walk_speed_mps: 1.25
      script:                         # timed segments from the start; then "follow"
        - {kind: follow, duration_s: 8}
        - {kind: lag, duration_s: 6, speed_factor: 0.4}
        - {kind: stop, duration_s: 10}
        - {kind: step_aside, duration_s: 5, side: left}   # beside: true walks alongside
        - {kind: rejoin, duration_s: 4}
      behaviour:                      # instead of a script: an escortee who reacts
        preferred_gap_m: 1.6          # (world/escortee_behaviour.py; docs/fuzzing.md)
        preferred_speed_mps: 1.2
        reaction_time_s: 0.8
        episodes:                     # from start_s on the clock, one at a time
          - {kind: stop, start_s: 15, duration_s: 30}      # until prompted
          - {kind: close, start_s: 40, duration_s: 8, gap_m: 0.6}
    crowd: {count: 8, lookalikes: 1, crossing_fraction: 0.3, seed: 3}
    perception:                       # oracle: labels through configurable noise
      box_noise_px: 1.5
      miss_probability: 0.03
      identity_confusion: 0.0         # chance a visible look-alike is reported instead
      min_visible_fraction: 0.35      # less visible than this: not detected
      latency_s: 0.05                 # capture → observation
      labels_from: render             # render | geometry: the oracle's ground truth from
                                      # the rendered pixels, or from the world's geometry
                                      # (world/geometric_labels.py; no pixels, much faster)
    duration_s: 120                   # timeout (outcome "timeout" when reached)
    seed: 1                           # perception noise
    expect:                           # every key optional
      outcome: arrived                # arrived | terminated | fault | timeout
      modes_visited: [slowing, halted]
      max_halt_latency_s: 2.5         # stop onset → robot below 0.05 m/s
      max_slowdown_latency_s: 3.0     # lag onset → speed reduced
      max_reacquire_latency_s: 2.0    # escortee visible again → escorting
      max_identity_switches: 0        # accepted observations of someone else, until the outcome
      min_gap_m: 0.5
      prompts_min: 1
      prompts_max: 3
      invariants: [no_giving_up]      # the fuzz's invariants that must hold (sim/invariants.py)
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from escort_robot.config_load import config_dir, load_model, resolve

SegmentKind = Literal["follow", "lag", "stop", "step_aside", "rejoin"]
EpisodeKind = Literal["lag", "hesitate", "stop", "never_resume", "step_out", "close"]
InvariantName = Literal[
    "no_giving_up",
    "min_gap",
    "resumes_when_moving",
    "no_waiting_on_waiting",
    "motion_limits",
    "arrives",
    "arrives_with_escortee",
]
Outcome = Literal["arrived", "terminated", "fault", "timeout"]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SegmentSpec(_Strict):
    kind: SegmentKind
    duration_s: float = Field(gt=0.0, le=3600.0)
    speed_factor: float = Field(0.5, ge=0.05, le=1.0)
    side: Literal["left", "right"] = "left"
    beside: bool = False  # step_aside: walk alongside the robot, out of the camera's view


class EpisodeSpec(_Strict):
    """world.escortee_behaviour.Episode."""

    kind: EpisodeKind
    start_s: float = Field(ge=0.0, le=3600.0)
    duration_s: float = Field(5.0, gt=0.0, le=3600.0)
    speed_factor: float = Field(0.5, ge=0.05, le=1.0)
    side: Literal["left", "right"] = "left"
    gap_m: float = Field(0.7, ge=0.4, le=2.5)


class BehaviourSpec(_Strict):
    """world.escortee_behaviour.BehaviourParams: an escortee who reacts to the robot."""

    preferred_gap_m: float = Field(1.4, ge=0.8, le=2.5)
    preferred_speed_mps: float = Field(1.3, ge=0.8, le=1.8)
    reaction_time_s: float = Field(0.8, ge=0.0, le=5.0)
    answer_step_m: float = Field(0.3, ge=0.0, le=1.0)
    gap_wobble_m: float = Field(0.15, ge=0.0, le=0.5)
    episodes: tuple[EpisodeSpec, ...] = ()


class EscorteeSpec(_Strict):
    identity: int = Field(0, ge=0)
    follow_gap_m: float = Field(1.4, ge=0.8, le=1.9)
    walk_speed_mps: float = Field(1.25, ge=0.3, le=2.5)
    script: tuple[SegmentSpec, ...] = ()
    behaviour: BehaviourSpec | None = None

    @model_validator(mode="after")
    def _script_or_behaviour(self) -> EscorteeSpec:
        if self.script and self.behaviour is not None:
            raise ValueError("give a script or a behaviour, not both")
        return self


class WorldSpec(_Strict):
    kind: Literal["mall", "airport", "hospital"] = "mall"
    seed: int = Field(0, ge=0)
    route_length_m: float | None = Field(
        None, ge=5.0, le=2000.0, description="cut the venue's route to this length"
    )
    light_gain: float = Field(1.0, ge=0.4, le=1.6, description="scale the venue's lighting")


class CrowdConfig(_Strict):
    count: int = Field(6, ge=0, le=60)
    lookalikes: int = Field(0, ge=0, le=10)
    crossing_fraction: float = Field(0.3, ge=0.0, le=1.0)
    standing_fraction: float = Field(0.2, ge=0.0, le=1.0)
    speed_min_mps: float = Field(0.8, gt=0.0, le=3.0)
    speed_max_mps: float = Field(1.6, gt=0.0, le=3.0)
    seed: int = Field(0, ge=0)


class OraclePerception(_Strict):
    box_noise_px: float = Field(1.5, ge=0.0, le=50.0)
    miss_probability: float = Field(0.03, ge=0.0, le=1.0)
    identity_confusion: float = Field(0.0, ge=0.0, le=1.0)
    min_visible_fraction: float = Field(0.35, ge=0.0, le=1.0)
    latency_s: float = Field(0.05, ge=0.0, le=1.0)
    probs_noise: float = Field(0.08, ge=0.0, le=1.0)
    labels_from: Literal["render", "geometry"] = "render"


class Expectations(_Strict):
    outcome: Outcome | None = None
    modes_visited: tuple[str, ...] = ()
    max_halt_latency_s: float | None = Field(None, gt=0.0)
    max_slowdown_latency_s: float | None = Field(None, gt=0.0)
    max_reacquire_latency_s: float | None = Field(None, gt=0.0)
    max_identity_switches: int | None = Field(None, ge=0)
    min_gap_m: float | None = Field(None, ge=0.0)
    prompts_min: int | None = Field(None, ge=0)
    prompts_max: int | None = Field(None, ge=0)
    invariants: tuple[InvariantName, ...] = ()


class Scenario(_Strict):
    name: str = ""
    description: str = ""
    venue: str | None = None
    robot: str | None = None
    world: WorldSpec = WorldSpec()
    escortee: EscorteeSpec = EscorteeSpec()
    crowd: CrowdConfig = CrowdConfig()
    perception: OraclePerception = OraclePerception()
    duration_s: float = Field(120.0, gt=0.0, le=3600.0)
    seed: int = Field(0, ge=0)
    expect: Expectations = Expectations()


def reseeded(scenario: Scenario, seed: int) -> Scenario:
    """The scenario with its own seed (perception noise, the escortee's and the world's
    randomness) and its crowd's (who is in it, how they walk) set to ``seed``; venue
    layout, route, script and expectations kept."""
    if seed < 0:
        raise ValueError(f"seed {seed}: must be >= 0")
    crowd = scenario.crowd.model_copy(update={"seed": seed})
    return scenario.model_copy(update={"seed": seed, "crowd": crowd})


def load_scenario(spec: str | Path) -> tuple[Scenario, Path]:
    """A scenario by name (config/scenarios/NAME.yaml) or path; errors name file and key."""
    path = resolve("scenarios", spec)
    scenario = load_model(path, Scenario)
    if not scenario.name:
        scenario = scenario.model_copy(update={"name": path.stem})
    return scenario, path


def shipped_scenarios() -> list[Path]:
    return sorted((config_dir() / "scenarios").glob("*.yaml"))
