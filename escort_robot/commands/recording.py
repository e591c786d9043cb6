"""`escort-robot replay FILE`, `escort-robot report FILE --out DIR` and
`escort-robot recording recover FILE [--out F]`.

replay exits 0 when every decision matches the recording, 1 when some differ, and 2
for bad input (missing or unreadable file, invalid configuration). replay and report
print a line for each loss in a cut or damaged file. recover writes a complete MCAP
file (summary, indexes, footer) from whatever of FILE is readable: exit 0, or 2.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import yaml

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_file, output_folder
from escort_robot.config import Config
from escort_robot.config_load import ConfigError, load_config


def register(sub: Any) -> None:
    rp = sub.add_parser(
        "replay",
        help="re-run tracker, behaviours and motion on a recording; report differing decisions",
    )
    rp.add_argument("file", type=Path, help="an MCAP recording (escort-robot run/sim --record)")
    rp.add_argument(
        "--venue", help="load the configuration from files with this venue instead of the recorded"
    )
    rp.add_argument("--robot", help="robot name or path (with --venue: instead of diffbot)")
    rp.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change one setting, e.g. escort.stop_detection.hold_s=1.0 (repeatable)",
    )
    rp.add_argument("--json", dest="json_out", type=output_file, help="write the full report here")
    rp.add_argument(
        "--max-differences", type=int, default=10, help="differences to print (default 10)"
    )
    rp.set_defaults(func=run_replay)

    rep = sub.add_parser("report", help="timeline plot and summary of a recording")
    rep.add_argument("file", type=Path, help="an MCAP recording")
    rep.add_argument(
        "--out", type=output_folder, required=True, help="folder for timeline.png, summary"
    )
    rep.set_defaults(func=run_report)

    group = sub.add_parser("recording", help="tools for recording files (recover)")
    tools = group.add_subparsers(dest="recording_command", metavar="TOOL", required=True)
    rec = tools.add_parser(
        "recover",
        help="rewrite a cut or damaged recording as a complete MCAP file every tool opens",
    )
    rec.add_argument("file", type=Path, help="the recording (cut by a crash, or damaged)")
    rec.add_argument(
        "--out", type=Path, help="the new file (default FILE.recovered.mcap; never overwritten)"
    )
    rec.set_defaults(func=run_recover)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["a.b=1", "a.c=x"]`` -> ``{"a": {"b": 1, "c": "x"}}`` (values parsed as YAML)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        parts = key.strip().split(".")
        if not sep or not all(parts):
            raise UsageError(f"--set wants KEY=VALUE with a dotted key, got {item!r}")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise UsageError(f"--set {key}: cannot parse the value {text!r}") from None
        node = out
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise UsageError(f"--set {key}: {part} is set to a value and a section")
            node = child
        node[parts[-1]] = value
    return out


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def replay_config(
    recorded: dict[str, Any] | None,
    venue: str | None,
    robot: str | None,
    overrides: dict[str, Any],
) -> Config | None:
    """The configuration to replay with; None: the recorded one unchanged."""
    try:
        if venue is not None or robot is not None:
            return load_config(venue=venue, robot=robot, overrides=overrides or None)
        if not overrides:
            return None
        if recorded is None:
            raise UsageError("the recording holds no configuration to change: give --venue")
        # The operator section is masked in recordings and plays no part in replay.
        base = {k: v for k, v in recorded.items() if k != "operator"}
        return load_config(overrides=_merge(base, overrides))
    except ConfigError as exc:
        raise UsageError(
            "configuration invalid: " + "; ".join(str(i) for i in exc.issues)
        ) from None


def run_replay(args: argparse.Namespace) -> int:
    from escort_robot.recording.reader import RecordingReadError, read_recording
    from escort_robot.runtime.replay import replay

    if args.max_differences < 0:
        raise UsageError("--max-differences must be >= 0")
    overrides = parse_overrides(args.overrides)
    try:
        rec = read_recording(args.file, frames=False)
        cfg = replay_config(rec.config_data, args.venue, args.robot, overrides)
        report = replay(rec, cfg)
    except RecordingReadError as exc:
        raise UsageError(str(exc)) from None
    for line in rec.loss_lines():
        print(f"note: {line}")
    for line in report.summary_lines(args.max_differences):
        print(line)
    if args.json_out is not None:
        args.json_out.parent.mkdir(parents=True, exist_ok=True)
        args.json_out.write_text(json.dumps(report.to_json(), indent=2) + "\n")
    return 0 if report.identical else 1


def run_report(args: argparse.Namespace) -> int:
    from escort_robot.recording.reader import RecordingReadError, read_recording
    from escort_robot.recording.report import report_recording

    try:
        rec = read_recording(args.file)
    except RecordingReadError as exc:
        raise UsageError(str(exc)) from None
    if not rec.ticks:
        raise UsageError(f"{args.file}: holds no ticks to report on")
    try:
        summary = report_recording(rec, args.out)
    except OSError as exc:
        raise UsageError(f"cannot write the report to {args.out}: {exc.strerror or exc}") from None
    print(f"wrote {args.out / 'timeline.png'} and {args.out / 'summary.json'}")
    print(
        f"{summary['duration_s']:.1f} s, modes {', '.join(summary['modes_visited'])}; "
        f"{len(summary['transitions'])} transitions, {len(summary['prompts'])} prompts, "
        f"{len(summary['faults'])} faults"
    )
    for line in rec.loss_lines():
        print(f"note: {line}")
    return 0


def run_recover(args: argparse.Namespace) -> int:
    from escort_robot.recording.recover import RecoverError, recover

    try:
        report = recover(args.file, args.out)
    except RecoverError as exc:
        raise UsageError(f"recording recover: {exc}") from None
    except OSError as exc:  # the target's disk filled up, say
        raise UsageError(f"recording recover: cannot write: {exc.strerror or exc}") from None
    for line in report.lines():
        print(line)
    return 0
