"""`escort-robot sim`: one scenario through the closed-loop simulator (or, with --fuzz,
many drawn escorts checked against the invariants: sim/fuzz.py, docs/fuzzing.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_file, output_folder
from escort_robot.config_load import ConfigError, load_config

VIDEO_WH = (640, 360)
MAX_EPISODES_SHOWN = 5  # wrong-person episodes printed; summary.json has them all


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "sim",
        help="run a scenario in the synthetic world, the controller driving the mocked base",
    )
    parser.add_argument("--scenario", help="scenario name (config/scenarios/NAME.yaml) or path")
    parser.add_argument(
        "--fuzz",
        type=int,
        metavar="N",
        help="instead of a scenario: draw N escorts (venue, route, crowd, escortee "
        "behaviour, lighting) from --seed and check the invariants on each; fuzz.json and "
        "a replayable scenario per violating run in --out (docs/fuzzing.md)",
    )
    parser.add_argument("--venue", help="override the scenario's venue config (name or path)")
    parser.add_argument(
        "--perception", choices=("oracle", "network"), default="oracle", help="default: oracle"
    )
    parser.add_argument("--model", type=Path, help="model folder for --perception network")
    parser.add_argument(
        "--out", type=output_folder, help="write summary.json, commands.csv, timeline.png"
    )
    parser.add_argument(
        "--seed",
        type=int,
        help="run with this seed for the crowd and the perception noise, as --seeds does "
        "(--video renders at 640x360: with the network that is another course)",
    )
    parser.add_argument(
        "--seeds",
        metavar="LIST",
        help="run once per seed (e.g. 11-15 or 3,7,9), each with that seed for the crowd "
        "and the perception noise; prints how many met the expectations (sweep.json in --out)",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="--seeds, --fuzz: runs at a time, one process each (default 1)",
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        metavar="SWEEP",
        help="--seeds: compare with an earlier sweep of the scenario (its sweep.json or "
        "folder), seed by seed, and say whether the difference is more than chance",
    )
    parser.add_argument("--video", action="store_true", help="also write video.mp4 with overlays")
    parser.add_argument("--record", type=output_file, help="record the run to this MCAP file")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="--fuzz: continue the fuzz whose fuzz.json --out holds (same --fuzz, --seed, "
        "--perception, --model): its finished runs are kept, only the missing ones run",
    )
    parser.add_argument(
        "--check", action="store_true", help="exit 1 when an expectation is not met"
    )
    parser.add_argument("--live", action="store_true", help="print transitions as they happen")
    parser.add_argument(
        "--operator",
        action="store_true",
        help="run in real time with the operator view: start, cancel and reset from the page",
    )
    parser.add_argument("--port", type=int, default=None, help="operator view port (--operator)")
    parser.set_defaults(func=run)


def network_perception(model: Path | None, venue: str | None = None) -> Any:
    """The EscortE pipeline for --perception network (raises UsageError when unusable)."""
    from escort_robot.sim.network_perception import (
        NetworkPerceptionError,
        load_network_perception,
    )

    try:
        return load_network_perception(model, venue)
    except NetworkPerceptionError as exc:
        raise UsageError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    from escort_robot.sim.scenario import load_scenario

    if args.seed is not None and args.seed < 0:
        raise UsageError("--seed must be >= 0")
    if args.fuzz is not None:
        return run_fuzz(args)
    if args.resume:
        raise UsageError("--resume continues a fuzz: it needs --fuzz N and --out DIR")
    if args.scenario is None:
        raise UsageError("give --scenario NAME (or --fuzz N)")
    if args.video and args.out is None:
        raise UsageError("--video needs --out DIR")
    try:
        scenario, path = load_scenario(args.scenario)
    except ConfigError as exc:
        raise UsageError(f"bad scenario:\n  {exc}") from None
    if args.baseline is not None and args.seeds is None:
        raise UsageError("--baseline compares sweeps: it needs --seeds")
    if args.seeds is not None:
        return run_sweep(args, scenario, path)
    if args.operator:
        return run_operator(scenario, args.port)
    if args.jobs != 1:
        raise UsageError("--jobs is for --seeds")
    venue = args.venue or scenario.venue
    perception = network_perception(args.model, venue) if args.perception == "network" else None
    summary = execute(
        scenario,
        path,
        out=args.out,
        venue=args.venue,
        perception=perception,
        seed=args.seed,
        video=args.video,
        record=args.record,
        live=args.live,
    )
    if args.check and not summary["expectations_met"]:
        return 1
    if summary.get("recording_stopped"):
        from escort_robot.recording.target import EXIT_RECORDING_STOPPED

        return EXIT_RECORDING_STOPPED
    return 0


def run_sweep(args: argparse.Namespace, scenario: Any, path: Path) -> int:
    """--seeds: the scenario once per seed; a line per run and the rate met."""
    from escort_robot.sim.sweep import SeedListError, format_row, format_total, parse_seeds, sweep

    clashing = [
        flag
        for flag, given in (
            ("--seed", args.seed is not None),
            ("--video", args.video),
            ("--record", args.record is not None),
            ("--live", args.live),
            ("--operator", args.operator),
        )
        if given
    ]
    if clashing:
        raise UsageError(f"--seeds runs many escorts: {', '.join(clashing)} is for one run")
    if args.jobs < 1:
        raise UsageError(f"--jobs {args.jobs}: must be >= 1")
    try:
        seeds = parse_seeds(args.seeds)
    except SeedListError as exc:
        raise UsageError(f"--seeds {exc}") from None
    baseline = None
    if args.baseline is not None:
        from escort_robot.sim.compare import CompareError, check_pairs, load_sweep

        try:  # before any run: a wrong baseline should not cost a sweep
            baseline = load_sweep(args.baseline)  # its errors name the file
        except CompareError as exc:
            raise UsageError(f"--baseline {exc}") from None
        try:
            check_pairs(baseline, scenario.name, seeds)
        except CompareError as exc:
            raise UsageError(f"--baseline {args.baseline}: {exc}") from None
    venue = args.venue or scenario.venue
    # Fail on a bad configuration or an unusable model here, before any run starts.
    try:
        load_config(venue, scenario.robot)
    except ConfigError as exc:
        raise UsageError(f"bad configuration:\n  {exc}") from None
    model = None
    if args.perception == "network":
        from escort_robot.shipped import resolve_model

        network_perception(args.model, venue)
        model = resolve_model(args.model)  # recorded in sweep.json as the folder used
    print(
        f"scenario {scenario.name} ({path}): {len(seeds)} runs, perception {args.perception}, "
        f"{args.jobs} at a time",
        flush=True,
    )

    def done(row: dict[str, Any], n: int, total: int) -> None:
        print(f"  [{n}/{total}] {format_row(row)}", flush=True)

    rows = sweep(
        scenario,
        seeds,
        venue=args.venue,
        perception=args.perception,
        model=model,
        out=args.out,
        jobs=args.jobs,
        on_done=done,
    )
    met = sum(r["expectations_met"] for r in rows)
    print("in seed order:")
    for r in rows:
        print(f"  {format_row(r)}")
    print(format_total(rows))
    print(f"expectations met in {met} of {len(rows)} runs", flush=True)
    if baseline is not None:
        compared_with(baseline, args.baseline, scenario.name, rows, args.out)
    if args.out is not None:
        print(f"wrote {args.out}/sweep.json and seed_S/ for each run")
    return 1 if args.check and met < len(rows) else 0


def run_fuzz(args: argparse.Namespace) -> int:
    """--fuzz N: N drawn escorts, each checked against the invariants."""
    from tqdm import tqdm

    from escort_robot.sim.fuzz import MAX_ESCORTS, check_draw, fuzz
    from escort_robot.sim.fuzz_resume import Previous, ResumeError

    clashing = [
        flag
        for flag, given in (
            ("--scenario", args.scenario is not None),
            ("--seeds", args.seeds is not None),
            ("--venue", args.venue is not None),
            ("--baseline", args.baseline is not None),
            ("--video", args.video),
            ("--record", args.record is not None),
            ("--live", args.live),
            ("--operator", args.operator),
        )
        if given
    ]
    if clashing:
        raise UsageError(
            f"--fuzz draws its own escorts (venue included): {', '.join(clashing)} is for "
            "a scenario"
        )
    seed = 0 if args.seed is None else args.seed
    try:
        check_draw(args.fuzz, seed, args.jobs, "--fuzz", MAX_ESCORTS)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.resume and args.out is None:
        raise UsageError("--resume continues the fuzz in --out DIR: give --out")
    model = None
    if args.perception == "network":
        from escort_robot.shipped import resolve_model

        network_perception(args.model)  # fail here, before any run, when unusable
        model = resolve_model(args.model)
    print(
        f"fuzz: {args.fuzz} escorts from seed {seed}, perception {args.perception}, "
        f"{args.jobs} at a time",
        flush=True,
    )
    bars: list[Any] = []  # made once the runs to do are known (a resumed fuzz has some)

    def start(previous: Previous | None) -> None:
        kept = 0 if previous is None else len(previous.rows)
        if previous is not None:
            again = f", {previous.error_rows} that raised run again" if previous.error_rows else ""
            print(
                f"resuming {args.out}/fuzz.json: {kept} of {args.fuzz} escorts kept{again}, "
                f"{args.fuzz - kept} to run",
                flush=True,
            )
            if previous.code_unknown:
                print(
                    "warning: that fuzz.json does not say which code wrote it (no "
                    "code_fingerprint): its runs are kept as if this code had run them",
                    flush=True,
                )
        elif args.resume:
            print(f"nothing to resume in {args.out}: a new fuzz", flush=True)
        bars.append(tqdm(total=args.fuzz, initial=kept, unit="escort", dynamic_ncols=True))

    def done(row: dict[str, Any]) -> None:
        bar = bars[0]
        bar.update(1)
        if row["violations"]:
            bar.write(
                f"  {row['name']} ({row['venue']}, {row['outcome']}): "
                f"{', '.join(row['violations'])}"
            )

    try:
        record = fuzz(
            args.fuzz,
            seed,
            perception=args.perception,
            model=model,
            out=args.out,
            jobs=args.jobs,
            resume=args.resume,
            on_start=start,
            on_done=done,
        )
    except ResumeError as exc:  # before any run: the file is left as it is
        raise UsageError(str(exc)) from None
    finally:
        for bar in bars:
            bar.close()
    if record["resumed_runs"]:
        print(f"({record['resumed_runs']} of the {args.fuzz} kept from the fuzz.json resumed)")
    by = record["violations_by_invariant"]
    print(f"{record['violating_runs']} of {args.fuzz} escorts broke an invariant")
    for name, count in by.items():
        if count or name != "error":
            print(f"  {name:<24} {count}")
    gap = record["gap_error_m"]
    if gap["median_of_medians"] is not None:
        print(
            f"gap error (tracked - true) over the {gap['runs']} runs that saw the escortee: "
            f"median {gap['median_of_medians']:+.2f} m, 95th percentile "
            f"{gap['median_of_p95_abs']:.2f} m (medians of the runs')"
        )
    factor = record["realtime_factor_per_core"]
    if factor is not None:
        print(
            f"{record['sim_s']:.0f} s of escort in {record['wall_s']:.0f} s wall "
            f"({factor:.1f}x real time per core, CPU time)"
        )
    if args.out is not None:
        print(
            f"wrote {args.out}/fuzz.json and a scenario per violating run in {args.out}/violations/"
        )
    return 1 if args.check and record["violating_runs"] else 0


def compared_with(
    baseline: dict[str, Any],
    path: Path,
    scenario: str,
    rows: list[dict[str, Any]],
    out: Path | None,
) -> None:
    """--baseline: the paired comparison, printed (and comparison.json in --out)."""
    import json

    from escort_robot.sim.compare import CompareError, compare, format_comparison

    try:
        result = compare(baseline, {"scenario": scenario, "runs": rows})
    except CompareError as exc:
        print(f"against {path}: cannot compare: {exc}", flush=True)
        return
    print(f"against the baseline {path}:")
    for line in format_comparison(result):
        print(line)
    if out is not None:
        record = {"baseline": str(path), **result}
        (out / "comparison.json").write_text(json.dumps(record, indent=2))


def run_operator(scenario: Any, port: int | None) -> int:
    """Real-time simulation served to the operator page until Ctrl-C."""
    import os
    import secrets
    import time

    from escort_robot.hardware import LogPrompter
    from escort_robot.sim.live import LiveSim

    token = os.environ.get("ESCORT_OPERATOR_TOKEN") or secrets.token_urlsafe(18)
    overrides: dict[str, Any] = {"operator": {"token": token}}
    if port is not None:
        overrides["operator"]["port"] = port
    try:
        sim = LiveSim(scenario, overrides=overrides, prompter=LogPrompter())
    except ConfigError as exc:
        raise UsageError(f"bad configuration:\n  {exc}") from None
    with sim:
        print(f"operator view: {sim.server.url}  (token: {token})", flush=True)
        print("press Start on the page to begin the escort; Ctrl-C here to stop", flush=True)
        try:
            while not sim.errors:
                time.sleep(0.2)
        except KeyboardInterrupt:
            print("stopping: braking to zero", flush=True)
    if sim.errors:
        print(f"simulator failed: {sim.errors[0]!r}", file=sys.stderr)
        return 1
    return 0


def execute(
    scenario: Any,
    path: Path,
    *,
    out: Path | None,
    venue: str | None = None,
    perception: Any = None,
    seed: int | None = None,
    video: bool = False,
    record: Path | None = None,
    live: bool = False,
    record_overwrite: bool = False,
) -> dict[str, Any]:
    """Run ``scenario`` and write its outputs; shared by `sim` and `demo`.

    ``record_overwrite``: the demo rewrites its own output folder, recording included;
    ``sim --record`` never replaces a file."""
    from escort_robot.sim.closed_loop import run_scenario
    from escort_robot.sim.sim_report import sim_summary, write_outputs

    sink = None
    recorder = None
    kwargs: dict[str, Any] = {"venue": venue, "perception": perception, "seed": seed}
    if video:
        from escort_robot.viz.overlay import VideoSink, draw_overlay

        assert out is not None
        out.mkdir(parents=True, exist_ok=True)
        sink = VideoSink(str(out / "video.mp4"), fps=30.0)
        kwargs["render_wh"] = VIDEO_WH
        video_sink = sink

        def on_frame(image: Any, frame: Any, tick: Any) -> None:
            video_sink.write(
                draw_overlay(
                    image,
                    frame.observation,
                    tick.decision if tick else None,
                    tick.estimate if tick else None,
                    tick.command.twist.linear_mps if tick else None,
                    box_scale=VIDEO_WH[0] / 1280.0,
                )
            )

        kwargs["on_frame"] = on_frame
    if record is not None:
        from escort_robot.recording import Recorder, RecordingError

        try:
            recorder = Recorder(
                record,
                run_info={"command": "sim", "scenario": scenario.name},
                overwrite=record_overwrite,
            )
        except RecordingError as exc:
            raise UsageError(f"--record {exc}") from None
        kwargs["recorder"] = recorder
    if live:
        kwargs["listeners"] = [_live_printer]
    try:
        result = run_scenario(scenario, **kwargs)
    except ConfigError as exc:
        raise UsageError(f"bad configuration:\n  {exc}") from None
    finally:
        if sink is not None:
            sink.close()
        if recorder is not None:
            recorder.close()
    summary = write_outputs(result, out) if out else sim_summary(result)
    print_summary(summary, path, transitions=not live)
    if recorder is not None:
        print(f"--record {recorder.outcome()}" if recorder.stopped else recorder.outcome())
        summary["recording_stopped"] = recorder.stopped
    return summary


def _live_printer(record: Any) -> None:
    t = record.decision.transition
    if t is not None:
        print(
            f"  {t.stamp_s:7.2f} s  {t.from_mode.value:>10} -> {t.to_mode.value:<10} {t.reason}",
            flush=True,
        )
    if record.decision.prompt:
        print(f"  {record.stamp_s:7.2f} s  prompt: {record.decision.prompt}", flush=True)


def print_summary(summary: dict[str, Any], path: Path, transitions: bool = True) -> None:
    from escort_robot.sim.sim_report import failed_text
    from escort_robot.sim.wrong_person import describe

    out = sys.stdout
    print(f"scenario {summary['scenario']} ({path}) in venue {summary['venue']}", file=out)
    if transitions:
        for t in summary["transitions"]:
            print(
                f"  {t['stamp_s']:7.2f} s  {t['from']:>10} -> {t['to']:<10} {t['reason']}",
                file=out,
            )
        for p in summary["prompts"]:
            print(f"  {p['stamp_s']:7.2f} s  prompt: {p['text']}", file=out)
    for e in summary["events"]:
        lat = "never" if e["latency_s"] is None else f"{e['latency_s']:.2f} s"
        print(f"  event {e['event']} at {e['onset_s']:.2f} s: handled in {lat}", file=out)
    print(
        f"identity switches: {summary['identity_switches']}; "
        f"gap {summary['min_gap_m']:.2f}-{summary['max_gap_m']:.2f} m; "
        f"peak |accel| {summary['max_abs_accel_mps2']:.2f} m/s^2, "
        f"|jerk| {summary['max_abs_jerk_mps3']:.2f} m/s^3",
        file=out,
    )
    shown_episodes = summary["wrong_person_episodes"][:MAX_EPISODES_SHOWN]
    for e in shown_episodes:
        print(f"  wrong person {describe(e)}", file=out)
    more = len(summary["wrong_person_episodes"]) - len(shown_episodes)
    if more:
        print(f"  ... and {more} more wrong-person episodes (summary.json)", file=out)
    met = "met" if summary["expectations_met"] else "NOT met"
    print(f"outcome: {summary['outcome']}; expectations {met}", file=out)
    for f in summary["failed_expectations"]:
        print(f"  failed: {failed_text(f)}", file=out)
