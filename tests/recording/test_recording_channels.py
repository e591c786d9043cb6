"""Every channel round-trips through an MCAP file, non-finite floats included."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader

from escort_robot.config_load import load_config
from escort_robot.motion.profile import MotionSample
from escort_robot.recording import CHANNELS, Recorder, from_json, read_recording, to_json
from escort_robot.recording.schema import FORMAT_VERSION
from escort_robot.records import TickRecord
from escort_robot.types import (
    Action,
    BoxPx,
    Command,
    Decision,
    Estimate,
    Fault,
    Mode,
    Observation,
    Odometry,
    OperatorCommand,
    PersonDetection,
    Transition,
    Twist,
)

INF, NAN = math.inf, math.nan


def _person(x: float, identity: int | None) -> PersonDetection:
    return PersonDetection(BoxPx(x, 10.5, x + 80.25, 300.0), 0.87, 0.4 + x / 1000, identity)


def sample_ticks() -> list[TickRecord]:
    """Ticks that between them use every field and every optional being absent."""
    subject = _person(100.0, 7)
    obs_full = Observation(
        stamp_s=0.9833,
        frame_index=29,
        subject=subject,
        people=(subject, _person(400.0, None)),
        subject_distance_m=2.25,
        action_probs=(0.1, 0.2, 0.7),
        latency_s=0.0123,
    )
    obs_empty = Observation(stamp_s=1.01, frame_index=30, subject=None)
    est = Estimate(
        stamp_s=1.0,
        seen=False,
        gap_m=2.5,
        bearing_rad=-INF,
        gap_rate_mps=NAN,
        x_m=-2.5,
        y_m=0.1,
        action_probs=(0.2, 0.3, 0.5),
        action=Action.STOPPING,
        measurement_age_s=INF,
        confidence=0.0,
        gap_sigma_m=1.25,
        rejected_measurements=3,
    )
    transition = Transition(1.0, Mode.ESCORTING, Mode.HALTED, "escortee stopped")
    halt = Decision(
        stamp_s=1.0,
        mode=Mode.HALTED,
        target_linear_mps=0.0,
        reason="halted: escortee stopped, prompt 1/3",
        emergency=True,
        prompt="Please follow me.",
        transition=transition,
        disable_driver=True,
    )
    motion = MotionSample(Twist(0.3, -0.1), -0.5, 0.25, True, True, "ruckig: bad input")
    faults = (
        Fault(1.0, "driver", "DriverTimeoutError: no ack", {"port": "/dev/ttyACM0"}),
        Fault(1.0, "motion", "non-finite target"),
    )
    first = TickRecord(
        stamp_s=0.0,
        odometry=None,
        observation=None,
        accepted=None,
        estimate=None,
        decision=Decision(0.0, Mode.IDLE, 0.0, "waiting for start"),
        motion=MotionSample(Twist(0.0, 0.0), 0.0, 0.0, False),
        command=Command(0.0, Twist(0.0, 0.0), Mode.IDLE),
        operator=OperatorCommand.START,
    )
    second = TickRecord(
        stamp_s=1.0,
        odometry=Odometry(1.0, 1.5, -0.25, 3.1, 0.31, -0.1),
        observation=obs_full,
        accepted=False,
        estimate=est,
        decision=halt,
        motion=motion,
        command=Command(1.0, Twist(0.3, -0.1), Mode.HALTED, True, -0.5, 0.25),
        faults=faults,
        operator=OperatorCommand.ACKNOWLEDGE,
    )
    third = TickRecord(
        stamp_s=1.02,
        odometry=Odometry(1.02, 1.506, -0.25, 3.1, 0.29, 0.0),
        observation=obs_empty,
        accepted=True,
        estimate=est,
        decision=Decision(1.02, Mode.HALTED, 0.0, "halted"),
        motion=MotionSample(Twist(0.29, 0.0), -0.5, 0.0, False),
        command=Command(1.02, Twist(0.29, 0.0), Mode.HALTED),
        operator=OperatorCommand.RESET,
    )
    return [first, second, third]


def _gradient(h: int, w: int) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 255 // w, y * 255 // h, (x + y) * 127 // (w + h)], -1).astype(np.uint8)


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    path = tmp_path_factory.mktemp("channels") / "all.mcap"
    cfg = load_config(
        "airport", overrides={"escort": {"follow_gap_m": 1.75}, "recording": {"frame_every_n": 2}}
    )
    ticks = sample_ticks()
    image = _gradient(480, 640)
    with Recorder(path, cfg.recording) as rec:
        rec.record_config(cfg, 0.0)
        rec.record_event("start", "escort started by staff", 0.0)
        for t in ticks:
            rec.record_tick(t, reference_captured=t.stamp_s > 0.5)
        rec.record_reported_fault(Fault(1.01, "camera", "frames stalled for 0.4 s"))
        kept = [rec.record_frame(image, 0.5 + 0.1 * i) for i in range(3)]
    return {"path": path, "cfg": cfg, "ticks": ticks, "image": image, "kept": kept}


def test_every_tick_field_round_trips(written: dict[str, Any]) -> None:
    rec = read_recording(written["path"])
    assert rec.truncated is None
    # to_json maps nan to "nan", so this compares nan-aware and field by field.
    # The recorder fills reference_captured from its argument when the record lacks it.
    expected = [replace(t, reference_captured=t.stamp_s > 0.5) for t in written["ticks"]]
    assert [to_json(t) for t in rec.ticks] == [to_json(t) for t in expected]
    est = rec.ticks[1].estimate
    assert est is not None
    assert est.measurement_age_s == INF and est.bearing_rad == -INF and math.isnan(est.gap_rate_mps)
    assert est.action is Action.STOPPING
    assert rec.ticks[1].faults[0].details == {"port": "/dev/ttyACM0"}
    assert [i.reference_captured for i in rec.tick_infos] == [False, True, True]
    assert [t.operator for t in rec.ticks] == [
        OperatorCommand.START,
        OperatorCommand.ACKNOWLEDGE,
        OperatorCommand.RESET,
    ]


def test_config_events_faults_prompts_transitions_round_trip(written: dict[str, Any]) -> None:
    rec = read_recording(written["path"])
    assert rec.config == written["cfg"]
    assert rec.config is not None and rec.config.escort.follow_gap_m == 1.75
    assert [(e.kind, e.text) for e in rec.events] == [("start", "escort started by staff")]
    assert rec.reported_faults == [Fault(1.01, "camera", "frames stalled for 0.4 s")]
    assert [(p.stamp_s, p.text) for p in rec.prompts] == [(1.0, "Please follow me.")]
    assert rec.transitions == [Transition(1.0, Mode.ESCORTING, Mode.HALTED, "escortee stopped")]
    assert rec.metadata["escort_robot"]["format_version"] == FORMAT_VERSION


def test_frames_are_decimated_downscaled_jpegs(written: dict[str, Any]) -> None:
    rec = read_recording(written["path"])
    assert written["kept"] == [True, False, True]  # frame_every_n = 2
    assert [round(f.stamp_s, 6) for f in rec.frames] == [0.5, 0.7]
    img = rec.frames[0].image()
    width = written["cfg"].recording.frame_jpeg_width_px
    assert img.shape == (480 * width // 640, width, 3)
    small = written["image"][:: 640 // width, :: 640 // width].astype(float)
    assert np.abs(img.astype(float) - small).mean() < 6.0  # JPEG, not garbage


def _problems(schema: dict[str, Any], value: Any) -> list[str]:
    """What a standard JSON Schema 2020-12 validator finds wrong with ``value``."""
    Draft202012Validator.check_schema(schema)
    return [e.message for e in Draft202012Validator(schema).iter_errors(value)]


def test_messages_are_plain_json_that_match_their_schemas(written: dict[str, Any]) -> None:
    def no_constants(name: str) -> None:
        raise AssertionError(f"JSON has the non-standard constant {name}")

    topics = {spec.topic: spec for spec in CHANNELS.values()}
    seen: dict[str, int] = {}
    with open(written["path"], "rb") as f:
        reader = make_reader(f)  # a complete file: mcap's indexed reader works too
        for schema, channel, message in reader.iter_messages():
            spec = topics[channel.topic]
            assert channel.message_encoding == "json"
            assert schema is not None and schema.encoding == "jsonschema"
            assert json.loads(schema.data) == spec.schema
            value = json.loads(message.data, parse_constant=no_constants)
            assert _problems(spec.schema, value) == [], channel.topic
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
    assert set(seen) == set(topics), f"channels never written: {set(topics) - set(seen)}"


def test_a_before_acquisition_estimate_validates(written: dict[str, Any]) -> None:
    # The probe's case: "'nan' is not of type 'number'" for the tracker's estimate
    # before it ever measured the escortee (nan gap rate, infinite measurement age).
    from escort_robot.tracking.tracker import SubjectTracker

    cfg = written["cfg"]
    tracker = SubjectTracker(cfg.tracking, cfg.robot.camera, max_perception_age_s=0.5)
    est = tracker.estimate(0.0, Odometry(0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert not est.seen and est.measurement_age_s == INF
    value = json.loads(json.dumps(to_json(est)))
    assert _problems(CHANNELS["estimate"].schema, value) == []
    assert value["non_finite"]["measurement_age_s"] == "inf"
    assert value["measurement_age_s"] is None
    back = from_json(Estimate, value)
    assert back.measurement_age_s == INF
    assert [to_json(back)] == [to_json(est)]


def test_the_config_message_validates_with_its_constraints(written: dict[str, Any]) -> None:
    from escort_robot.config_load import config_as_dict

    schema = CHANNELS["config"].schema
    data = json.loads(json.dumps(config_as_dict(written["cfg"])))
    assert _problems(schema, data) == []
    bad = json.loads(json.dumps(data))
    bad["escort"]["cruise_speed_mps"] = -1.0
    bad["escort"]["not_a_key"] = 1
    assert len(_problems(schema, bad)) == 2  # the range and the unknown key


def _foxglove_problems(schema: dict[str, Any], where: str) -> list[str]:
    """What Foxglove's / Lichtblick's JSON-schema reader rejects: a type union other
    than one type and null, anyOf/oneOf/$ref, objects without properties."""
    kind = schema.get("type")
    if isinstance(kind, list):
        rest = [k for k in kind if k != "null"]
        kind = rest[0] if len(rest) == 1 else None
    if kind not in ("object", "array", "string", "number", "integer", "boolean"):
        return [f"{where}: type {schema.get('type')!r}"]
    if "anyOf" in schema or "oneOf" in schema or "$ref" in schema:
        return [f"{where}: combinator"]
    if kind == "object":
        if "properties" not in schema:
            return [f"{where}: object without properties"]
        out: list[str] = []
        for key, prop in schema["properties"].items():
            out += _foxglove_problems(prop, f"{where}.{key}")
        return out
    if kind == "array":
        return _foxglove_problems(schema["items"], f"{where}[]")
    return []


@pytest.mark.parametrize("name", sorted(CHANNELS))
def test_schemas_are_readable_by_foxglove(name: str) -> None:
    assert _foxglove_problems(CHANNELS[name].schema, name) == []


def test_schema_check_rejects_wrong_messages() -> None:
    schema = CHANNELS["estimate"].schema
    good = json.loads(json.dumps(to_json(sample_ticks()[1].estimate)))
    assert _problems(schema, good) == []
    assert _problems(schema, {**good, "gap_m": "far"})
    assert _problems(schema, {**good, "gap_m": "nan"})  # format 1's strings: no longer valid
    assert _problems(schema, {**good, "action": "RUNNING"})
    assert _problems(schema, {k: v for k, v in good.items() if k != "seen"})
    assert _problems(schema, {**good, "non_finite": {"gap_m": "huge"}})


def test_format_1_recordings_still_read() -> None:
    # Format 1 wrote non-finite floats as the strings "nan", "inf", "-inf" in place.
    est = sample_ticks()[1].estimate
    assert est is not None
    old = json.loads(json.dumps(to_json(est)))
    for path, kind in old.pop("non_finite").items():
        *parents, last = path.split(".")
        node = old
        for part in parents:
            node = node[int(part)] if isinstance(node, list) else node[part]
        node[int(last) if isinstance(node, list) else last] = kind
    assert old["measurement_age_s"] == "inf"
    assert to_json(from_json(Estimate, old)) == to_json(est)
    assert FORMAT_VERSION == "2"


def test_malformed_values_are_rejected_not_guessed() -> None:
    good = to_json(Odometry(1.0, 2.0, 3.0, 0.5, 0.1, 0.0))
    assert from_json(Odometry, good) == Odometry(1.0, 2.0, 3.0, 0.5, 0.1, 0.0)
    with pytest.raises(ValueError):
        from_json(Odometry, {**good, "x_m": "infinity"})
    with pytest.raises(ValueError):
        from_json(Odometry, {**good, "x_m": True})


def test_recorder_survives_an_unencodable_record(tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    ticks = sample_ticks()
    broken = TickRecord(**{**ticks[1].__dict__, "decision": "not a decision"})  # type: ignore[arg-type]
    with Recorder(path, background=False) as rec:
        rec.record_tick(ticks[0])
        rec.record_tick(broken)
        rec.record_tick(ticks[2])
    back = read_recording(path)
    assert [t.stamp_s for t in back.ticks] == [0.0, 1.02]


@pytest.mark.parametrize("background", [True, False])
def test_frames_from_a_camera_thread_interleave_with_ticks(
    tmp_path: Path, background: bool
) -> None:
    import threading

    path = tmp_path / "threads.mcap"
    base = sample_ticks()[0]
    image = _gradient(120, 160)
    with Recorder(path, background=background) as rec:
        camera = threading.Thread(
            target=lambda: [rec.record_frame(image, i / 30) for i in range(60)]
        )
        camera.start()
        for k in range(300):
            rec.record_tick(TickRecord(**{**base.__dict__, "stamp_s": k * 0.02}))
        camera.join()
    back = read_recording(path)
    assert [t.stamp_s for t in back.ticks] == [k * 0.02 for k in range(300)]
    every_n = rec.settings.frame_every_n
    assert len(back.frames) == len(range(0, 60, every_n))
    assert all(f.image().shape == (120, 160, 3) for f in back.frames)  # narrower: kept as is


def test_every_channel_is_documented() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "recording.md").read_text()
    missing = [s.topic for s in CHANNELS.values() if f"`{s.topic}`" not in doc]
    assert not missing, f"docs/recording.md does not describe {missing}"
