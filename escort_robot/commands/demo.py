"""`escort-robot demo`: the simulated escort the README opens with."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from escort_robot.commands.outputs import output_folder
from escort_robot.commands.sim import execute, network_perception
from escort_robot.shipped import resolve_model


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "demo",
        help="a closed-loop escort through a crowded mall: video, timeline, summary, recording",
    )
    parser.add_argument("--out", type=output_folder, default="runs/demo", help="default: runs/demo")
    parser.add_argument("--model", type=Path, help="model folder (default: the shipped model)")
    parser.add_argument("--no-video", action="store_true", help="skip video.mp4 (faster)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from escort_robot.sim.scenario import load_scenario

    scenario, path = load_scenario("demo")
    model = resolve_model(args.model)
    if model is not None:
        perception = network_perception(model, scenario.venue)
        print(f"perception: EscortE network from {model}")
    else:
        perception = None
        print(
            "perception: ORACLE (ground truth through noise) — no trained EscortE model is "
            "shipped yet; pass --model DIR to use one"
        )
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    print(f"escorting through {scenario.world.kind} (scenario {path.name}); as it happens:")
    summary = execute(
        scenario,
        path,
        out=args.out,
        perception=perception,
        video=not args.no_video,
        record=args.out / "recording.mcap",
        live=True,
        record_overwrite=True,  # the demo's folder is its own output, rewritten each run
    )
    took = time.perf_counter() - started
    print(
        f"wrote {args.out}/ (video.mp4, timeline.png, summary.json, recording.mcap) in {took:.0f} s"
    )
    if not summary["expectations_met"]:
        # Shown, not hidden: the summary above lists each unmet expectation. The demo is
        # a showcase; `escort-robot sim --scenario demo --check` is the strict gate.
        print(
            "note: the escort finished but did not meet all of the demo scenario's "
            "expectations (listed above); `escort-robot sim --scenario demo --check` fails "
            "on them"
        )
    ok = summary["outcome"] in ("arrived", "terminated") and not summary.get("faults")
    if ok and summary.get("recording_stopped"):
        from escort_robot.recording.target import EXIT_RECORDING_STOPPED

        return EXIT_RECORDING_STOPPED
    return 0 if ok else 1
