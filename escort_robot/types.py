"""Plain data that crosses a stage boundary.

Every object here is a small frozen dataclass with units in its field names, so a
recording of them is enough to replay the controller without camera or network.

Frames: the *robot frame* has x forward, y left, z up, origin on the floor under the
base centre. The rear camera looks along -x, so an escortee behind the robot has
x_m < 0. ``gap_m`` is the planar distance from the base centre to the escortee;
``bearing_rad`` is measured from the robot's rear axis (-x), positive to the robot's
left (+y), so a person straight behind has bearing 0.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field


class Action(enum.IntEnum):
    """The escortee's behaviour, in the paper's class order."""

    FOLLOWING = 0  # gap under the follow gap (2 m in the paper)
    LAGGING = 1  # gap over the follow gap and still walking
    STOPPING = 2  # stationary


ACTION_NAMES: tuple[str, ...] = tuple(a.name.lower() for a in Action)
N_ACTIONS = len(Action)


class Mode(enum.Enum):
    """Escort state-machine modes."""

    IDLE = "idle"
    ACQUIRING = "acquiring"
    ESCORTING = "escorting"
    SLOWING = "slowing"
    HALTED = "halted"  # halt-and-prompt: controlled stop, power kept (IEC 60204-1 cat. 2)
    TERMINATED = "terminated"  # emergency-profile stop, then driver disabled (cat. 1)
    ARRIVED = "arrived"
    FAULT = "fault"


MOVING_MODES = frozenset({Mode.ESCORTING, Mode.SLOWING})


@dataclass(frozen=True, slots=True)
class BoxPx:
    """Axis-aligned box in image pixels (x to the right, y down)."""

    x1_px: float
    y1_px: float
    x2_px: float
    y2_px: float

    @property
    def width_px(self) -> float:
        return self.x2_px - self.x1_px

    @property
    def height_px(self) -> float:
        return self.y2_px - self.y1_px

    @property
    def centre_x_px(self) -> float:
        return 0.5 * (self.x1_px + self.x2_px)

    def is_finite(self) -> bool:
        fin = math.isfinite
        return fin(self.x1_px) and fin(self.y1_px) and fin(self.x2_px) and fin(self.y2_px)

    def iou(self, other: BoxPx) -> float:
        """Intersection over union with ``other`` (0 for boxes without area)."""
        ix = max(0.0, min(self.x2_px, other.x2_px) - max(self.x1_px, other.x1_px))
        iy = max(0.0, min(self.y2_px, other.y2_px) - max(self.y1_px, other.y1_px))
        inter = ix * iy
        union = self.width_px * self.height_px + other.width_px * other.height_px - inter
        return inter / union if union > 0 else 0.0


@dataclass(frozen=True, slots=True)
class PersonDetection:
    """One person found in a frame."""

    box: BoxPx
    score: float  # detector confidence in [0, 1]
    reid_distance: float | None = None  # L2 distance of its embedding to the reference
    identity: int | None = None  # ground truth, only in simulation / labelled data
    # The real-image detector's box of this person (``box`` itself where that detector's
    # box was kept), when it found them: the tracker ranges by it (docs/tracking.md).
    real_box: BoxPx | None = None


@dataclass(frozen=True, slots=True)
class Observation:
    """What perception reports for one camera frame.

    ``subject`` is the person perception believes is the escortee (None: absent).
    ``subject_distance_m`` is set when a sensor measured the distance directly
    (depth camera, oracle); otherwise the tracker derives it from the box.
    ``action_probs`` is the network's (following, lagging, stopping) distribution for
    the subject, None while its window is still filling or the subject is absent.
    """

    stamp_s: float  # capture time on the controller's clock
    frame_index: int
    subject: PersonDetection | None
    people: tuple[PersonDetection, ...] = ()
    subject_distance_m: float | None = None
    action_probs: tuple[float, float, float] | None = None
    latency_s: float = 0.0  # capture -> observation published


@dataclass(frozen=True, slots=True)
class Estimate:
    """The tracker's belief about the escortee at ``stamp_s``."""

    stamp_s: float
    seen: bool  # a real measurement is younger than the configured maximum age
    gap_m: float
    bearing_rad: float
    gap_rate_mps: float  # d(gap)/dt, positive while the escortee falls behind
    x_m: float  # escortee position in the robot frame
    y_m: float
    action_probs: tuple[float, float, float]  # smoothed; sums to 1
    action: Action  # hysteresis-filtered decision
    measurement_age_s: float  # since the last accepted measurement (inf: never)
    confidence: float  # in [0, 1]: falls as the position covariance grows
    gap_sigma_m: float = 0.0  # 1-sigma of the gap
    rejected_measurements: int = 0  # gated out since the last accepted one


@dataclass(frozen=True, slots=True)
class Twist:
    """A velocity command in the robot frame."""

    linear_mps: float
    angular_radps: float

    def is_finite(self) -> bool:
        return math.isfinite(self.linear_mps) and math.isfinite(self.angular_radps)


ZERO_TWIST = Twist(0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Odometry:
    """The base's own report of where it is and how fast it moves."""

    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    linear_mps: float
    angular_radps: float


class OperatorCommand(enum.Enum):
    START = "start"  # capture the reference and begin the escort
    CANCEL = "cancel"  # end the escort now (controlled stop)
    ACKNOWLEDGE = "acknowledge"  # staff acknowledged a prompt / termination
    RESET = "reset"  # explicit reset after a fault or emergency stop


@dataclass(frozen=True, slots=True)
class BehaviourInput:
    """Everything the state machine sees in one tick."""

    stamp_s: float
    estimate: Estimate | None  # None until a reference has been captured
    at_goal: bool = False
    fault: str | None = None  # a safety event this tick (latched by the safety layer)
    operator: OperatorCommand | None = None
    reference_captured: bool = False
    # The speed the base was commanded last tick (m/s): a halted robot leads off only
    # from rest (behaviours' lead-off rules), and a stop read while the gap says the
    # escortee keeps pace with the moving robot does not halt it.
    linear_mps: float = 0.0


@dataclass(frozen=True, slots=True)
class Transition:
    stamp_s: float
    from_mode: Mode
    to_mode: Mode
    reason: str


@dataclass(frozen=True, slots=True)
class Decision:
    """The state machine's output for one tick."""

    stamp_s: float
    mode: Mode
    target_linear_mps: float  # before jerk limiting
    reason: str
    emergency: bool = False  # brake on the emergency profile
    prompt: str | None = None  # say this now (None: nothing new to say)
    transition: Transition | None = None
    disable_driver: bool = False  # terminate: once stopped, disable the driver


@dataclass(frozen=True, slots=True)
class MotionSample:
    """One tick of the speed profiler's output (escort_robot.motion).

    ``emergency``: the emergency limits governed this tick (requested, a RuckigError
    brake, or the hand-over back to normal). ``resynced``: the current speed was
    reset from odometry before planning (the commanded speed may jump). ``error``:
    what went wrong this tick (non-finite target or odometry, a ruckig failure).
    """

    twist: Twist
    linear_accel_mps2: float
    angular_accel_radps2: float
    emergency: bool
    resynced: bool = False
    error: str | None = None


@dataclass(frozen=True, slots=True)
class Command:
    """What the control loop sent to the base in one tick."""

    stamp_s: float
    twist: Twist
    mode: Mode
    emergency: bool = False
    linear_accel_mps2: float = 0.0
    angular_accel_radps2: float = 0.0


@dataclass(frozen=True, slots=True)
class Fault:
    stamp_s: float
    source: str  # "perception", "driver", "motion", "safety", "camera", ...
    message: str
    details: dict[str, str] = field(default_factory=dict)
