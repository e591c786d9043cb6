"""What one control tick saw and did: the record the recorder, replay and the operator view read.

It lives below the runtime (it imports only :mod:`escort_robot.types`), so that
``recording`` and ``operator`` read ticks without importing the orchestrator that
produces them.
"""

from __future__ import annotations

from dataclasses import dataclass

from escort_robot.types import (
    Command,
    Decision,
    Estimate,
    Fault,
    MotionSample,
    Observation,
    Odometry,
    OperatorCommand,
    Twist,
)


@dataclass(frozen=True)
class TickRecord:
    """Everything one tick saw and did (what a recording needs to replay it)."""

    stamp_s: float
    odometry: Odometry | None
    observation: Observation | None  # the observation consumed this tick, if any
    accepted: bool | None  # tracker verdict on that observation
    estimate: Estimate | None
    decision: Decision
    motion: MotionSample
    command: Command
    faults: tuple[Fault, ...] = ()
    operator: OperatorCommand | None = None
    # What replay needs to reproduce the tick exactly.
    reference_captured: bool | None = None
    at_goal: bool | None = None
    target: Twist | None = None  # behaviours' speed + heading's angular, before ruckig
    last_ack_s: float | None = None
