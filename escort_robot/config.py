"""The typed, frozen configuration: one object merged from defaults + venue + robot.

Every field carries its unit in its name and a description; ranges are checked by
pydantic at load, cross-field rules in :mod:`escort_robot.config_load`. Unknown keys
are errors (``extra="forbid"``). Load with :func:`escort_robot.config_load.load_config`.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator

# Longest text the robot says (prompts, the termination announcement): a few seconds
# of speech. A longer text is a mistake, and would hold espeak for minutes.
MAX_SPOKEN_CHARS = 200

# An operator token shorter than this is guessable from the LAN.
MIN_TOKEN_CHARS = 16
MAX_TOKEN_CHARS = 256


class _Section(BaseModel):
    # allow_inf_nan=False: every float in the configuration is finite (.inf, .nan are
    # refused at load, naming the key); each field's range says what is physical.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


# --------------------------------------------------------------------------- control


class ControlConfig(_Section):
    rate_hz: float = Field(50.0, ge=10.0, le=500.0, description="control loop rate")
    max_perception_age_s: float = Field(
        0.3, gt=0.0, le=2.0, description="older perception counts as 'subject not seen'"
    )
    driver_ack_timeout_s: float = Field(
        0.2, gt=0.0, le=2.0, description="no acknowledgement for this long: stop and fault"
    )
    odometry_resync_mps: float = Field(
        0.15,
        gt=0.0,
        le=2.0,
        description="resynchronise the speed profile from odometry beyond this deviation",
    )


# ---------------------------------------------------------------------------- escort


class SlowdownConfig(_Section):
    """Speed while the escortee lags: a function of the gap.

    At gap <= follow_gap_m the robot cruises; at gap >= lag_gap_m it creeps at
    min_creep_speed_mps; in between the law interpolates:
      linear:    v = cruise - (cruise - creep) * s
      quadratic: v = cruise - (cruise - creep) * s**2   (gentle at first)
      sqrt:      v = cruise - (cruise - creep) * sqrt(s) (eager at first)
    with s = (gap - follow) / (lag - follow).
    """

    law: Literal["linear", "quadratic", "sqrt"] = "linear"
    exit_margin_m: float = Field(
        0.3, ge=0.0, le=2.0, description="hysteresis: leave slowing when gap < follow - margin"
    )
    exit_hold_s: float = Field(
        1.0,
        ge=0.0,
        le=10.0,
        description="... and the escortee has been following that close this long (no "
        "escorting/slowing chatter on a gap read near the follow gap)",
    )


class StopDetectionConfig(_Section):
    probability: float = Field(
        0.6, gt=0.0, lt=1.0, description="smoothed P(stopping) that counts as stopped"
    )
    hold_s: float = Field(0.5, ge=0.0, le=5.0, description="stopped for this long: halt")
    resume_probability: float = Field(
        0.6, gt=0.0, lt=1.0, description="smoothed P(following)+P(lagging) that counts as moving"
    )
    resume_hold_s: float = Field(0.5, ge=0.0, le=5.0, description="moving for this long: resume")
    start_grace_s: float = Field(
        2.0,
        ge=0.0,
        le=10.0,
        description="no stop detection this long after setting off or re-acquiring: the "
        "escortee was standing (at the start, or behind the halted robot) and the action "
        "window still remembers it",
    )


class PromptConfig(_Section):
    text: str = Field("Please follow me.", min_length=1, max_length=MAX_SPOKEN_CHARS)
    lost_text: str = Field(
        "I can't see you. Please step behind me.", min_length=1, max_length=MAX_SPOKEN_CHARS
    )
    interval_s: float = Field(6.0, gt=0.5, le=120.0, description="re-prompt period while halted")
    max_prompts: int = Field(3, ge=1, le=20, description="prompts before termination")
    lost_delay_s: float = Field(
        1.5,
        ge=0.0,
        le=10.0,
        description="a halt because the escortee was not seen prompts only this long after "
        "it began (a detector's brief miss ends sooner, and the robot halts regardless); "
        "below interval_s",
    )


class LeadOffConfig(_Section):
    """How the halted robot leads off first, as a human guide does (README table rows
    ``lead_off``, ``lead_off_blind``, ``not_following``): a prompt, a moment to react,
    then a slow walk at ``speed_mps`` while it watches whether the escortee comes."""

    speed_mps: float = Field(
        0.35,
        gt=0.0,
        le=1.0,
        description="lead off (and set off after a re-acquisition beyond follow_gap_m) at "
        "this speed: a person following slower than ~0.2 m/s reads as standing (the "
        "paper's rule: stationary under 0.15 m/s), so a follower must visibly walk; "
        "below cruise_speed_mps",
    )

    delay_s: float = Field(
        1.5,
        ge=0.0,
        le=30.0,
        description="after each prompt of a halt, wait this long for the escortee to move "
        "first before leading off (a person's reaction time)",
    )
    watch_s: float = Field(
        3.0,
        gt=0.0,
        le=30.0,
        description="lead off this long watching: a stop or a loss does not halt meanwhile; "
        "after it, an escortee neither seen walking nor keeping up halts the robot again",
    )
    max_gap_rate_mps: float = Field(
        0.3,
        ge=0.0,
        le=2.0,
        description="seen within lag_gap_m and the gap growing no faster than this: "
        "near and not walking away, so the robot may lead off",
    )
    blind_gap_m: float = Field(
        3.0,
        ge=0.0,
        le=5.0,
        description="halted because unseen, last measured this close: the escortee is "
        "probably waiting below or beside the camera's view, or hidden behind someone, so "
        "the robot leads off too and they come into view following it (a lead-off never "
        "postpones the halt's end; 0: never)",
    )


class TerminateConfig(_Section):
    """What happens when the escort is given up.

    The stop itself is not configurable: emergency deceleration profile, then the
    driver is disabled (IEC 60204-1 category 1).
    """

    announce_text: str = Field(
        "I am stopping the escort. Staff have been notified.",
        min_length=1,
        max_length=MAX_SPOKEN_CHARS,
    )
    call_staff: bool = Field(True, description="raise an operator alert on termination")


class EscortConfig(_Section):
    cruise_speed_mps: float = Field(1.0, gt=0.0, le=2.0)
    min_creep_speed_mps: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="slowest non-zero speed: at lag_gap_m, and while a stop is being confirmed",
    )
    follow_gap_m: float = Field(2.0, gt=0.3, le=10.0, description="paper's following gap")
    lag_gap_m: float = Field(3.5, gt=0.5, le=15.0, description="gap at which the robot creeps")
    halt_gap_m: float = Field(
        4.0,
        gt=0.5,
        le=20.0,
        description="escortee this far behind for stop_detection.hold_s: halt and prompt, "
        "whatever the action head says (a creeping robot only gets this far ahead of "
        "someone slower than its creep speed)",
    )
    min_gap_m: float = Field(
        0.5,
        gt=0.0,
        le=3.0,
        description="the escortee is never to be nearer than this (base centre to person): "
        "the venue's minimum gap, which the fuzz's min_gap invariant checks; below "
        "follow_gap_m - slowdown.exit_margin_m",
    )
    slowdown: SlowdownConfig = SlowdownConfig()
    stop_detection: StopDetectionConfig = StopDetectionConfig()
    prompt: PromptConfig = PromptConfig()
    lead_off: LeadOffConfig = LeadOffConfig()
    lost_timeout_s: float = Field(
        20.0, gt=0.0, le=600.0, description="subject unseen this long: terminate"
    )
    unseen_grace_s: float = Field(
        0.5, ge=0.0, le=10.0, description="subject unseen this long while moving: halt"
    )
    acquire_timeout_s: float = Field(
        15.0, gt=0.0, le=300.0, description="no subject after start for this long: terminate"
    )
    arrival_radius_m: float = Field(0.5, gt=0.05, le=5.0)
    terminate: TerminateConfig = TerminateConfig()


# --------------------------------------------------------------------------- tracking


# A box's bottom edge is the nearest foot and its silhouette the body's near side, so
# the range a box gives is short of the person's centre -- the point the tracker follows
# and the gap is measured to -- by about this much: 0.19 m on 25 k fully visible escortee
# boxes of the synthetic world (median, steady from 1.5 to 5 m). Calibrate per camera.
RANGE_OFFSET_M = 0.19


class TrackingConfig(_Section):
    person_height_m: float = Field(1.7, gt=0.8, le=2.3, description="assumed for box range")
    range_offset_m: float = Field(
        RANGE_OFFSET_M,
        ge=0.0,
        le=0.5,
        description="the body's centre lies this far beyond the range a box gives",
    )
    # The detector's box calibration (tracking/calibration.py): None takes the model
    # folder's measured box_calibration.json, and without one the ideal detector's.
    box_top_inset_fraction: float | None = Field(
        None,
        ge=-0.25,
        lt=0.4,
        description="the detector's box top lies this fraction of the person's image height "
        "below their head, at every scale (negative: above it; None: the model's measured "
        "calibration, by scale where it has one, else 0, on it, as the oracle's; "
        "docs/tracking.md)",
    )
    box_bottom_inset_fraction: float | None = Field(
        None,
        ge=-0.25,
        lt=0.4,
        description="the detector's box bottom lies this fraction of the person's image "
        "height above their feet, at every scale (negative: below them; None: the model's "
        "calibration, else 0; docs/tracking.md)",
    )
    box_width_m: float | None = Field(
        None,
        ge=0.1,
        le=1.5,
        description="the detector's box width of a walking adult cut at head and feet (the "
        "range of a close escortee; None: the model's calibration, else 0.47 m, rendered "
        "boxes; docs/tracking.md)",
    )
    accel_noise_mps2: float = Field(
        1.5, gt=0.0, le=20.0, description="white-acceleration process noise (std)"
    )
    range_noise_fraction: float = Field(
        0.06, gt=0.0, le=1.0, description="range measurement std as a fraction of range"
    )
    lateral_noise_m: float = Field(0.08, gt=0.0, le=2.0)
    gate_probability: float = Field(
        0.999, gt=0.5, lt=1.0, description="chi-square gate (2 dof) on the innovation"
    )
    max_position_sigma_m: float = Field(
        2.5, gt=0.0, le=20.0, description="coasting beyond this uncertainty: track lost"
    )
    reacquire_frames: int = Field(
        5,
        ge=1,
        le=30,
        description="once the escortee has gone unseen (max_perception_age_s), this many "
        "consecutive mutually consistent subject boxes restart the track; 1: the first one",
    )
    bottom_cut_band_fraction: float = Field(
        0.1,
        ge=0.0,
        le=0.3,
        description="the bottom of a box cut at the top (a close person) within this "
        "fraction of the image height of the bottom border counts as cut (the feet out of "
        "view): a network's box of a close person stops up to ~100 px of 720 short of the "
        "border; 0.15 read it better on recorded frames but was not shown better in the "
        "closed loop (docs/tracking.md); the other boxes' band is 0.1",
    )
    action_filter: Literal["hmm", "ema"] = "hmm"
    action_stay_probability: float = Field(
        0.97, gt=0.5, lt=1.0, description="HMM: chance per frame that the action persists"
    )
    action_ema_alpha: float = Field(0.2, gt=0.0, le=1.0, description="EMA smoothing weight")
    action_hysteresis: float = Field(
        0.3, ge=0.0, lt=0.5, description="a new action must lead the old by this margin"
    )
    action_evidence_exponent: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        description="HMM: the network's per-frame likelihoods are raised to this power "
        "(consecutive outputs are correlated; see docs/tracking.md)",
    )


# ------------------------------------------------------------------------ perception


class PerceptionConfig(_Section):
    reid_threshold: float | None = Field(
        None,
        gt=0.0,
        le=10.0,
        description="L2 embedding distance under which a person is the escortee; None: the "
        "model's calibrated threshold (a model without one uses the paper's 1.5)",
    )
    window_frames: int = Field(60, ge=2, le=600, description="action window w")
    gallery_size: int = Field(
        32,
        ge=1,
        le=64,
        description="recent confident embeddings of the escortee kept beside the reference",
    )
    use_motion_gate: bool = Field(
        True,
        description="match against the tracker's predicted box (the gated rule); false: the "
        "paper's rule, appearance alone",
    )
    min_person_score: float | None = Field(
        None,
        gt=0.0,
        lt=1.0,
        description="detector score from which a box is a person; None: the model's own "
        "(dense_head.json's person_score; 0.3 where it has none)",
    )
    backend: Literal["auto", "torch", "onnx", "onnx-int8"] = Field(
        "auto",
        description="inference engine (onnx*: the model folder's ONNX files); auto: torch "
        "where the CPU has AMX, else onnx-int8 when the model has it",
    )
    precision: Literal["auto", "fp32", "bf16"] = Field(
        "auto", description="torch backend autocast; auto: bf16 where the CPU has it natively"
    )
    real_detector: Literal["auto", "on", "off"] = Field(
        "auto",
        description="the model's real-image person detector fused with its dense head "
        "(fetched by `escort-robot models fetch`): auto uses it when fetched (a warning "
        "when not), on refuses to start without it, off runs the synthetic-trained head alone",
    )
    real_detector_every_frames: int = Field(
        2,
        ge=1,
        le=10,
        description="the real-image detector starts on every n-th frame; the frames between "
        "fuse the boxes it found last (the dense head and the tracker carry the motion)",
    )
    real_detector_pipelined: bool = Field(
        True,
        description="the real-image detector runs beside the next frame's network and its "
        "boxes join that frame, one frame late, so it never holds a frame up (the first "
        "frame of an escort waits for its own); false: every frame waits for its own",
    )
    threads: int | None = Field(
        1,
        ge=1,
        le=64,
        description="torch / ONNX Runtime / OpenCV threads; 1 is fastest end to end on 2 cores "
        "beside the capture and control threads; null: all",
    )
    max_people: int = Field(
        20, ge=1, le=64, description="people per frame given person vectors, best scores first"
    )
    # Which detected person is the escortee: the associator's gated rule (tracking/
    # associator.py; the section keeps its keys, perception hands it the people). An
    # offset is measured in body heights (the predicted box's height), a distance in
    # L2 units of the ReID embedding.
    motion_weight: float = Field(
        0.5,
        ge=0.0,
        le=10.0,
        description="matching cost (L2 units) of one body height of offset between a "
        "person's box centre and the tracker's predicted box",
    )
    motion_gate: float = Field(
        1.5,
        ge=0.0,
        le=10.0,
        description="offset (body heights) from the predicted box beyond which a person is "
        "not the escortee",
    )
    height_gate: float = Field(
        1.8,
        gt=1.0,
        le=10.0,
        description="ratio: a box this many times shorter or taller than the predicted one "
        "is not the escortee (their torso boxed alone when too close, someone at another range)",
    )
    confident_fraction: float = Field(
        0.6,
        ge=0.0,
        le=1.0,
        description="gallery update only for a match whose distance is under this fraction "
        "of the ReID threshold,",
    )
    confident_margin: float = Field(
        0.3, ge=0.0, le=10.0, description="... with everyone else at least this much farther (L2)"
    )
    confident_motion: float = Field(
        0.5,
        ge=0.0,
        le=10.0,
        description="... within this many body heights of the predicted box,",
    )
    gallery_anchor_factor: float = Field(
        1.5,
        gt=0.0,
        le=10.0,
        description="... and within this many ReID thresholds of the reference embedding",
    )
    gallery_every_frames: int = Field(
        10, ge=1, le=1000, description="at most one gallery addition per this many frames"
    )
    track_reid_factor: float = Field(
        3.0,
        ge=0.0,
        le=20.0,
        description="while tracking, a match must be under this many times the median ReID "
        "distance of the escortee's recent matches (never under track_floor times the "
        "threshold); 0: off",
    )
    track_floor: float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description="the track threshold is never under this fraction of the ReID threshold",
    )
    track_history_frames: int = Field(
        30, ge=1, le=1000, description="the escortee's recent matches the median is taken over"
    )
    track_min_history: int = Field(
        10,
        ge=1,
        le=1000,
        description="matches needed before the track threshold applies (at most "
        "track_history_frames)",
    )
    track_memory_frames: int = Field(
        30,
        ge=1,
        le=10000,
        description="frames without a match after which the track threshold is forgotten",
    )
    bystander_memory_frames: int = Field(
        0,
        ge=0,
        le=10000,
        description="frames a confident match's bystanders (the other people of its frame) "
        "are remembered; a person nearer one of them than to the escortee's gallery is not "
        "the escortee; 0: off",
    )
    bystander_size: int = Field(
        32, ge=1, le=1000, description="bystander embeddings remembered (the newest)"
    )
    bystander_margin: float = Field(
        0.0,
        ge=0.0,
        le=10.0,
        description="a person is refused as nearer a bystander only by at least this much (L2)",
    )
    bystander_max_overlap: float = Field(
        0.2,
        ge=0.0,
        le=1.0,
        description="a box sharing more than this fraction of its area with the subject's "
        "is no bystander (a second box on the escortee, or whoever they walk behind)",
    )
    action_min_valid_frames: int | None = Field(
        None,
        ge=1,
        le=600,
        description="frames of the action window the escortee must have been seen in before "
        "the action head runs; null: half the window",
    )


# ---------------------------------------------------------------------------- limits


class AxisLimits(_Section):
    # Upper bounds: far beyond any indoor base, short of numbers that break the maths.
    velocity: float = Field(gt=0.0, le=10.0, description="|v| max (m/s or rad/s)")
    acceleration: float = Field(gt=0.0, le=50.0, description="|a| max (m/s^2 or rad/s^2)")
    jerk: float = Field(gt=0.0, le=500.0, description="|j| max (m/s^3 or rad/s^3)")


class ProfileLimits(_Section):
    linear: AxisLimits
    angular: AxisLimits


class Limits(_Section):
    """Normal profile for all motion; emergency profile for terminate and faults."""

    normal: ProfileLimits
    emergency: ProfileLimits


class VenueConfig(_Section):
    name: str = "generic"
    limits: Limits = Limits(
        normal=ProfileLimits(
            linear=AxisLimits(velocity=1.2, acceleration=0.5, jerk=1.0),
            angular=AxisLimits(velocity=1.0, acceleration=1.5, jerk=4.0),
        ),
        emergency=ProfileLimits(
            linear=AxisLimits(velocity=1.2, acceleration=1.2, jerk=5.0),
            angular=AxisLimits(velocity=1.0, acceleration=3.0, jerk=10.0),
        ),
    )


# ----------------------------------------------------------------------------- robot


class KinematicsConfig(_Section):
    kind: Literal["differential"] = "differential"
    wheel_radius_m: float = Field(0.08, ge=0.01, le=1.0)
    track_width_m: float = Field(0.45, ge=0.05, le=3.0)
    # Quadrature edges per wheel turn, gearbox included: a 100 k-line encoder behind a
    # 25:1 gearbox is 10 M. More would overflow the drivers' 32-bit speed registers.
    encoder_counts_per_rev: int = Field(4096, ge=1, le=10_000_000)


class CameraMount(_Section):
    width_px: int = Field(1280, ge=32, le=8192)
    height_px: int = Field(720, ge=32, le=8192)
    fps: float = Field(30.0, ge=1.0, le=240.0)
    hfov_deg: float = Field(90.0, gt=10.0, lt=179.0)
    fx_px: float | None = Field(
        None,
        gt=0.0,
        description="overrides hfov_deg when given; the field of view it implies across "
        "width_px must lie in hfov_deg's range",
    )
    fy_px: float | None = Field(None, gt=0.0, description="the same, across height_px")
    cx_px: float | None = Field(None, description="principal point, inside [0, width_px]")
    cy_px: float | None = Field(None, description="principal point, inside [0, height_px]")
    height_m: float = Field(1.1, gt=0.1, le=3.0, description="optical centre above floor")
    pitch_deg: float = Field(10.0, ge=-45.0, le=60.0, description="downward tilt")
    offset_x_m: float = Field(-0.25, ge=-2.0, le=2.0, description="camera x in robot frame")

    # Fields validate in order, so width_px and height_px are in ``info.data`` (absent
    # when they were refused themselves: then there is nothing to compare with).
    @field_validator("fx_px", "fy_px")
    @classmethod
    def _focal_length_is_physical(cls, value: float | None, info: ValidationInfo) -> float | None:
        size_key = "width_px" if info.field_name == "fx_px" else "height_px"
        size = info.data.get(size_key)
        if value is None or size is None:
            return value
        fov_deg = math.degrees(2.0 * math.atan(size / (2.0 * value)))
        if not 10.0 < fov_deg < 179.0:
            lo, hi = (size / (2.0 * math.tan(math.radians(a / 2))) for a in (179.0, 10.0))
            raise ValueError(
                f"implies a {fov_deg:.3g} deg field of view across {size_key} ({size}); "
                f"expected {lo:.4g} < {info.field_name} < {hi:.4g} px (10 to 179 deg)"
            )
        return value

    @field_validator("cx_px", "cy_px")
    @classmethod
    def _principal_point_is_in_the_image(
        cls, value: float | None, info: ValidationInfo
    ) -> float | None:
        size_key = "width_px" if info.field_name == "cx_px" else "height_px"
        size = info.data.get(size_key)
        if value is None or size is None:
            return value
        if not 0.0 <= value <= size:
            raise ValueError(f"must lie inside the image: 0 <= {info.field_name} <= {size}")
        return value


class RobotConfig(_Section):
    name: str = "robot"
    kinematics: KinematicsConfig = KinematicsConfig()
    limits: Limits = VenueConfig().limits
    command_watchdog_s: float = Field(
        0.5, gt=0.0, le=2.0, description="the base stops itself without a command this long"
    )
    camera: CameraMount = CameraMount()


# ---------------------------------------------------------------------- operator view


class OperatorConfig(_Section):
    host: str = Field("127.0.0.1", description="bind address; localhost unless configured")
    port: int = Field(8765, ge=0, le=65535)
    token: str | None = Field(
        None,
        max_length=MAX_TOKEN_CHARS,
        description="required for every endpoint that moves the robot; None: disabled. "
        "Better kept out of the venue file: see escort_robot.operator_token",
    )


class RecordingConfig(_Section):
    frame_jpeg_width_px: int = Field(320, ge=32, le=4096)
    frame_every_n: int = Field(3, ge=1, le=1000)
    flush_interval_s: float = Field(1.0, gt=0.0, le=1.0)


# ----------------------------------------------------------------------------- whole


class Config(_Section):
    control: ControlConfig = ControlConfig()
    escort: EscortConfig = EscortConfig()
    tracking: TrackingConfig = TrackingConfig()
    perception: PerceptionConfig = PerceptionConfig()
    venue: VenueConfig = VenueConfig()
    robot: RobotConfig = RobotConfig()
    operator: OperatorConfig = OperatorConfig()
    recording: RecordingConfig = RecordingConfig()

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control.rate_hz

    def effective_limits(self) -> Limits:
        """Venue and robot limits combined: the most restrictive wins, per value."""
        return combine_limits(self.venue.limits, self.robot.limits)


def _min_axis(a: AxisLimits, b: AxisLimits) -> AxisLimits:
    return AxisLimits(
        velocity=min(a.velocity, b.velocity),
        acceleration=min(a.acceleration, b.acceleration),
        jerk=min(a.jerk, b.jerk),
    )


def _min_profile(a: ProfileLimits, b: ProfileLimits) -> ProfileLimits:
    return ProfileLimits(
        linear=_min_axis(a.linear, b.linear), angular=_min_axis(a.angular, b.angular)
    )


def combine_limits(a: Limits, b: Limits) -> Limits:
    return Limits(
        normal=_min_profile(a.normal, b.normal), emergency=_min_profile(a.emergency, b.emergency)
    )
