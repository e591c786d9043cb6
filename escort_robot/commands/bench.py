"""`escort-robot bench control|render|perception|runtime --json OUT`.

Speed and memory targets live here, never in timed unit tests.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path
from typing import Any

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_file


def machine_info() -> dict[str, Any]:
    import os

    import torch

    info: dict[str, Any] = {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor() or "unknown",
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
    }
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    info["cpu_model"] = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return info


def register(sub: Any) -> None:
    parser = sub.add_parser("bench", help="benchmarks that write JSON")
    bsub = parser.add_subparsers(dest="bench_command", metavar="WHAT")
    bsub.required = True

    control = bsub.add_parser("control", help="control tick cost and loop jitter at 100 Hz")
    control.add_argument("--json", dest="json_out", type=output_file, help="write results here")
    control.add_argument("--seconds", type=float, default=10.0, help="real-time run length")
    control.add_argument("--rate-hz", type=float, default=100.0)
    control.add_argument(
        "--priority",
        type=int,
        default=0,
        help="run the loop under SCHED_FIFO at this priority (1-99), as on the robot",
    )
    control.set_defaults(func=run_control)

    render = bsub.add_parser("render", help="synthetic-world rendering speed on one core")
    render.add_argument("--json", dest="json_out", type=output_file)
    render.add_argument("--frames", type=int, default=300)
    render.set_defaults(func=run_render)

    perception = bsub.add_parser(
        "perception", help="joint network vs a two-stage pipeline: per-frame latency, fps"
    )
    perception.add_argument("--json", dest="json_out", type=output_file, help="write results here")
    perception.add_argument(
        "--model",
        help="model folder, or 'default' for the shipped one (default: random weights of the "
        "default spec)",
    )
    perception.add_argument(
        "--backend", default="auto", choices=("auto", "torch", "onnx", "onnx-int8")
    )
    perception.add_argument(
        "--precision", default="auto", choices=("auto", "fp32", "bf16"), help="torch backend"
    )
    perception.add_argument("--threads", type=int, default=2, help="torch / ORT threads")
    perception.add_argument("--frames", type=int, default=100, help="timed frames (configured)")
    perception.set_defaults(func=run_perception)

    runtime = bsub.add_parser(
        "runtime",
        help="threaded runtime: capture-to-command latency, frame drops, loop jitter",
    )
    runtime.add_argument(
        "--camera", required=True, metavar="SPEC", help="e.g. mock://?fps=30, file://clip.mp4"
    )
    runtime.add_argument("--json", dest="json_out", type=output_file)
    runtime.add_argument("--seconds", type=float, default=10.0, help="real-time run length")
    runtime.add_argument(
        "--perception-ms", type=float, default=30.0, help="CPU burnt per frame by the stand-in"
    )
    runtime.add_argument(
        "--priority", type=int, default=0, help="SCHED_FIFO priority for the control thread"
    )
    runtime.add_argument(
        "--model",
        help="run this EscortE model folder ('default': the shipped one) instead of the stand-in",
    )
    runtime.add_argument(
        "--backend", choices=("auto", "torch", "onnx", "onnx-int8"), help="with --model"
    )
    runtime.add_argument(
        "--precision", choices=("auto", "fp32", "bf16"), help="with --model, torch"
    )
    runtime.add_argument("--threads", type=int, help="with --model: torch / ORT threads")
    runtime.add_argument("--venue", help="bench with this venue's configuration (as `run --venue`)")
    runtime.add_argument("--robot", help="bench with this robot's configuration (as `run --robot`)")
    runtime.add_argument(
        "--stages",
        type=int,
        choices=(1, 2),
        help="with --model: 2 runs the network of the next frame beside the rest of this "
        "one on a second thread, 1 each frame whole (default: 2 with 2+ cores)",
    )
    runtime.set_defaults(func=run_runtime)


def _write(result: dict[str, Any], out: Path | None) -> None:
    text = json.dumps(result, indent=2)
    print(text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")


def run_control(args: argparse.Namespace) -> int:
    from escort_robot.runtime.bench_control import bench_control

    if args.seconds <= 0 or args.rate_hz <= 0:
        raise UsageError("--seconds and --rate-hz must be positive")
    result = bench_control(duration_s=args.seconds, rate_hz=args.rate_hz, priority=args.priority)
    result["machine"] = machine_info()
    _write(result, args.json_out)
    return 0


def run_render(args: argparse.Namespace) -> int:
    from escort_robot.sim.bench_render import bench_render

    if args.frames <= 0:
        raise UsageError("--frames must be positive")
    result = bench_render(frames=args.frames)
    result["machine"] = machine_info()
    _write(result, args.json_out)
    return 0


def _model_folder(arg: str) -> Path:
    """A --model argument (a folder, or 'default' for the shipped model) as a folder."""
    from escort_robot.shipped import resolve_model

    model = resolve_model(arg)
    if model is None or not model.is_dir():
        raise UsageError(f"--model {arg}: no such model folder")
    return model


def run_runtime(args: argparse.Namespace) -> int:
    from escort_robot.config_load import ConfigError
    from escort_robot.hardware import HardwareError
    from escort_robot.runtime.bench_runtime import bench_runtime
    from escort_robot.runtime.realtime import StartError

    if args.seconds <= 0 or args.perception_ms < 0:
        raise UsageError("--seconds must be positive and --perception-ms not negative")
    model = None
    overrides = {
        k: v
        for k, v in (
            ("backend", args.backend),
            ("precision", args.precision),
            ("threads", args.threads),
        )
        if v is not None
    }
    if args.model is not None:
        model = _model_folder(args.model)
    elif overrides or args.stages is not None:
        raise UsageError("--backend, --precision, --threads and --stages need --model")
    try:
        result = bench_runtime(
            args.camera,
            duration_s=args.seconds,
            perception_cost_s=args.perception_ms * 1e-3,
            priority=args.priority,
            model=model,
            perception_overrides=overrides,
            perception_stages=args.stages,
            venue=args.venue,
            robot=args.robot,
        )
    except ConfigError as exc:
        issues = "; ".join(str(i) for i in exc.issues)
        raise UsageError(f"configuration invalid: {issues}") from None
    except (HardwareError, StartError, ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    except RuntimeError as exc:  # a corrupt model folder (CheckpointError)
        raise UsageError(f"--model {args.model}: {exc}") from None
    result["machine"] = machine_info()
    _write(result, args.json_out)
    return 0


def run_perception(args: argparse.Namespace) -> int:
    from escort_robot.perception.bench import bench_perception
    from escort_robot.perception.checkpoint import CheckpointError

    if args.frames <= 0 or args.threads <= 0:
        raise UsageError("--frames and --threads must be positive")
    model_dir = _model_folder(args.model) if args.model is not None else None
    try:
        result = bench_perception(
            model_dir=model_dir,
            backend=args.backend,
            precision=args.precision,
            threads=args.threads,
            frames=args.frames,
        )
    except (CheckpointError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    result["machine"] = machine_info()
    _write(result, args.json_out)
    return 0
