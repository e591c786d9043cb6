"""`escort-robot run`: the robot's program: camera, perception and the control loop.

    escort-robot run --venue airport --robot diffbot \\
        --camera 'v4l2:///dev/video0?fourcc=MJPG' --base roboclaw:///dev/ttyACM0 \\
        --model models/escort --record runs/today.mcap

Starting an escort: by default perception enrols the escortee from the first frame
it finds a person in, and the escort starts. With ``--operator`` the operator view
(docs/operator.md) is served and its Start button does that instead; ``--no-start``
never starts one. ``--perception scripted`` sees nobody, so the robot stays stopped:
camera and base bring-up without a model. SIGINT or SIGTERM brakes the robot to zero,
then the program exits; a second signal stops the base at once. Camera and base spec
strings, and these exit codes, are documented in hardware/README.md.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from escort_robot.cli import UsageError
from escort_robot.commands.outputs import output_file

if TYPE_CHECKING:
    from escort_robot.config import CameraMount, Config
    from escort_robot.hardware import Spec
    from escort_robot.runtime.realtime import FramePerception

log = logging.getLogger("escort_robot.run")

EXIT_OK = 0  # stopped as asked (signal, --max-frames, end of a file/folder), no fault
EXIT_FAULT = 1  # a fault during the run; the robot was braked to zero
EXIT_USAGE = 2  # bad input: arguments, configuration, spec, recording path, frame size
EXIT_MODEL = 3  # the perception model failed to load
EXIT_DEVICE = 4  # the camera or the base could not be opened
EXIT_RECORDING = 5  # as 0, but --record stopped early (disk full, a write error)

EPILOG = """exit codes:
  0  stopped as asked (SIGINT/SIGTERM, --max-frames, end of a file or folder), no fault
  1  a fault during the run (camera, perception, base): the robot was braked to zero
  2  bad input: arguments, configuration (also one a device cannot run with), device
     spec, recording path, frame size
  3  the perception model failed to load
  4  the camera or the base could not be opened
  5  the run ended without a fault, but its --record stopped early (disk full)"""

_CAMERA_SCHEMES = ("v4l2", "file", "rtsp", "rtsps", "http", "https", "gstreamer")


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "run",
        help="run the robot: camera, perception and the control loop on their own threads",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--venue", help="venue name (config/venues/NAME.yaml) or path")
    parser.add_argument("--robot", help="robot name (config/robots/NAME.yaml) or path")
    parser.add_argument(
        "--camera", required=True, metavar="SPEC", help="e.g. v4l2:///dev/video0, file://clip.mp4"
    )
    parser.add_argument(
        "--base", required=True, metavar="SPEC", help="e.g. roboclaw:///dev/ttyACM0, mock://"
    )
    parser.add_argument(
        "--model", type=Path, help="trained perception model folder (default: the shipped model)"
    )
    parser.add_argument(
        "--perception",
        choices=("model", "scripted"),
        default="model",
        help="model (needs --model) or scripted: sees nobody, the robot stays stopped",
    )
    parser.add_argument("--record", type=output_file, metavar="FILE", help="record the run to MCAP")
    parser.add_argument(
        "--record-ros2",
        action="store_true",
        help="also write ROS 2 channels (cmd_vel, odom, CompressedImage) that ros2 bag and "
        "Foxglove read (needs the ros2 extra)",
    )
    parser.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    parser.add_argument("--route", metavar="'X,Y X,Y ...'", help="waypoints (m, odometry frame)")
    parser.add_argument("--no-start", action="store_true", help="never enrol or start an escort")
    parser.add_argument(
        "--operator", action="store_true", help="serve the operator view; its Start starts"
    )
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        metavar="N",
        help="run the control thread under SCHED_FIFO at N (1-99; needs CAP_SYS_NICE)",
    )
    parser.add_argument(
        "--ros2",
        metavar="SPEC",
        help="publish diagnostics, escortee, mode and prompts to a ROS 2 graph, e.g. "
        "'ros2://?transport=zenoh&domain=0' (docs/ros2.md; needs the ros2 extra)",
    )
    parser.add_argument("--prompter", choices=("auto", "log", "console", "espeak"), default="auto")
    parser.add_argument(
        "--perception-stages",
        type=int,
        choices=(1, 2),
        help="2: the network of the next frame runs on its own thread beside the rest of "
        "this one; 1: each frame whole on one thread (default: 2 with 2+ cores)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from escort_robot.clock import MonotonicClock
    from escort_robot.config_load import ConfigError, load_config
    from escort_robot.hardware import (
        HardwareError,
        SpecError,
        open_base,
        open_camera,
        open_prompter,
    )
    from escort_robot.hardware.errors import DeviceConfigError
    from escort_robot.recording import Recorder, RecordingError
    from escort_robot.runtime.realtime import Runtime, RuntimeOptions, StartError, stop_on_signals
    from escort_robot.runtime.stack_factory import build_control_stack

    if args.record_ros2 and args.record is None:
        raise UsageError("--record-ros2 needs --record FILE")
    if args.max_frames is not None and args.max_frames < 1:
        raise UsageError("--max-frames must be at least 1")
    if not 0 <= args.rt_priority <= 99:
        raise UsageError("--rt-priority must be in 0..99")
    route = _route(args.route)
    try:
        cfg = load_config(venue=args.venue, robot=args.robot)
    except ConfigError as exc:
        issues = "; ".join(exc.lines(limit=5))
        log.error("refusing to start: configuration invalid: %s", issues)
        return EXIT_USAGE
    box_calibration = _box_calibration(args)  # before the model: a bad file fails fast
    perception = _perception(args, cfg)
    if perception is None:
        return EXIT_MODEL

    _ensure_schemes()
    clock = MonotonicClock()
    try:
        camera_spec = _with_robot_format(args.camera, cfg.robot.camera)
        camera = open_camera(camera_spec, clock)
        driver = open_base(args.base, clock, cfg.robot)
    except SpecError as exc:
        raise UsageError(str(exc)) from None
    except DeviceConfigError as exc:  # no restart can fix it: exit 2, which systemd keeps
        log.error("refusing to start: configuration the device cannot run: %s", exc)
        return EXIT_USAGE
    except HardwareError as exc:
        log.error("refusing to start: %s", exc)
        return EXIT_DEVICE
    recorder = None
    if args.record is not None:
        try:
            args.record.parent.mkdir(parents=True, exist_ok=True)
            recorder = Recorder(
                args.record,
                cfg.recording,
                run_info=_run_info(args),
                extra_channels=_ros2_channels() if args.record_ros2 else None,
            )
        except OSError as exc:
            raise UsageError(
                f"--record {args.record}: cannot create its folder: {exc.strerror or exc}"
            ) from None
        except RecordingError as exc:  # exists, a FIFO or device, unwritable folder
            raise UsageError(f"--record {exc}") from None
        if recorder.stopped:  # not even the header could be written (a full disk)
            recorder.close()
            raise UsageError(f"--record {args.record}: cannot write: {recorder.error}")

    prompter = open_prompter(args.prompter)
    stack = build_control_stack(
        cfg, driver, clock, route=route, prompter=prompter, box_calibration=box_calibration
    )
    graph = None
    if args.ros2 is not None:
        graph = _ros2_graph(args.ros2, cfg, camera, driver, clock)
        if graph is None:
            if recorder is not None:
                recorder.close()
            return EXIT_DEVICE
        stack.listeners.append(graph.on_tick)
    start: Literal["auto", "operator", "never"] = (
        "never" if args.no_start else "operator" if args.operator else "auto"
    )
    options = RuntimeOptions(
        max_frames=args.max_frames,
        start=start,
        control_priority=args.rt_priority,
        perception_stages=args.perception_stages,
    )
    info = f"base {args.base}, perception {args.perception}, start {start}"
    view = _operator_view() if args.operator else None
    try:
        runtime = Runtime(
            stack,
            camera,
            perception,
            recorder=recorder,
            options=options,
            run_info=info,
            frame_sink=None if view is None else view.put,
        )
    except ValueError as exc:  # e.g. two perception stages for a perception without them
        if recorder is not None:
            recorder.close()
        raise UsageError(f"--perception-stages: {exc}") from None
    server = None
    try:
        if view is not None:
            server = _serve(stack, cfg, view, runtime.arm_enrolment)
        with stop_on_signals(runtime):
            result = runtime.run()
    except StartError as exc:
        log.error("refusing to start: %s", exc)
        if recorder is not None:
            recorder.close()  # idempotent: keeps what it has, a valid file
        return EXIT_USAGE if exc.kind == "config" else EXIT_DEVICE
    finally:
        if server is not None:
            server.stop()
        if graph is not None:
            graph.close(close_transport=True)  # its zenoh / DDS session ends with the run
        prompter.close()
    code = EXIT_FAULT if result.faulted else EXIT_OK
    if recorder is not None:  # the recording's line closes the run's summary
        if recorder.stopped:
            log.error("--record %s", recorder.outcome())
            return code or EXIT_RECORDING
        log.info("%s", recorder.outcome())
    return code


def _ros2_channels() -> Any:
    try:
        from escort_robot.recording.ros2_channels import Ros2Channels
    except ImportError as exc:
        raise UsageError(f"--record-ros2 needs the ros2 extra: {exc}") from None
    return Ros2Channels()


def _ros2_graph(text: str, cfg: Config, camera: Any, driver: Any, clock: Any) -> Any:
    """The ROS 2 graph publisher (--ros2), or None after logging why the link failed."""
    from escort_robot.hardware import HardwareError, SpecError, parse_spec
    from escort_robot.hardware.ros2.transport import LINK_OPTIONS, LinkOptions

    try:
        spec = parse_spec(text)
        if spec.scheme != "ros2":
            raise SpecError(f"--ros2 {text}: expected a ros2:// spec")
        spec.check_known(LINK_OPTIONS)
        options = LinkOptions.from_spec(spec, node="escort_robot")
    except SpecError as exc:
        raise UsageError(str(exc)) from None
    try:
        from escort_robot.hardware.ros2.link import open_transport
        from escort_robot.runtime.ros2_graph import RosGraphPublisher

        transport = open_transport(options)
        return RosGraphPublisher(
            transport, robot_name=cfg.robot.name, camera=camera, base=driver, now_s=clock.now_s
        )
    except (HardwareError, ImportError) as exc:
        log.error("refusing to start: --ros2: %s", exc)
        return None


def _operator_view() -> Any:
    from escort_robot.operator import LatestFrame

    return LatestFrame(width_px=640)


def _serve(stack: Any, cfg: Config, view: Any, on_start: Any) -> Any:
    from escort_robot.operator import OperatorServer, OperatorServerError
    from escort_robot.runtime.realtime import StartError

    server = OperatorServer(stack, cfg.operator, frame_source=view.jpeg, on_start=on_start)
    try:
        return server.start()
    except OperatorServerError as exc:
        raise StartError(str(exc), "config") from None


def _perception(args: argparse.Namespace, cfg: Config) -> FramePerception | None:
    """The perception to run, or None after logging why the model did not load."""
    from escort_robot.runtime.realtime import NoSubjectPerception
    from escort_robot.shipped import resolve_model

    if args.perception == "scripted":
        return NoSubjectPerception()
    model = resolve_model(args.model)
    if model is None:
        raise UsageError(
            "no --model given, and this installation ships no trained model: pass "
            "--model DIR, or --perception scripted for bring-up (it sees nobody, so the "
            "robot stays stopped)"
        )
    if not model.is_dir():
        raise UsageError(f"--model {model}: no such folder")
    try:
        from escort_robot.perception.pipeline import EscortPerception, PipelineConfig

        settings = PipelineConfig.from_config(cfg.perception)
        loaded: FramePerception = EscortPerception.load(model, settings)
    except Exception as exc:  # any failure to load is a refusal to start, in one line
        log.error(
            "refusing to start: the model in %s failed to load: %s: %s",
            model,
            type(exc).__name__,
            exc,
        )
        log.debug("model load traceback", exc_info=True)
        return None
    return loaded


def _box_calibration(args: argparse.Namespace) -> Any:
    """The model folder's measured box calibration (None: scripted, or none there)."""
    from escort_robot.shipped import resolve_model
    from escort_robot.tracking.calibration import BoxCalibrationError, read_box_calibration

    if args.perception == "scripted":
        return None
    try:
        return read_box_calibration(resolve_model(args.model))
    except BoxCalibrationError as exc:
        raise UsageError(str(exc)) from None


def _route(route: str | None) -> list[tuple[float, float]] | None:
    """``--route 'X,Y X,Y ...'`` as waypoints (None: no steering until a navigation stack
    supplies it)."""
    from escort_robot.motion import PurePursuit

    if route is None:
        return None
    try:
        points = [tuple(float(v) for v in item.split(",")) for item in route.split()]
        if any(len(p) != 2 for p in points):
            raise ValueError("each waypoint is X,Y")
        waypoints = [(p[0], p[1]) for p in points]
        PurePursuit(waypoints)  # the follower's own checks (enough points, finite), now
    except ValueError as exc:
        raise UsageError(f"--route {route!r}: {exc}; expected 'X,Y X,Y ...' in metres") from None
    return waypoints


def _with_robot_format(text: str, mount: CameraMount) -> Spec:
    """A v4l2 spec without a size or rate asks for the robot's (the intrinsics' size);
    a ros2 camera checks its CameraInfo against the robot's size and intrinsics."""
    from escort_robot.hardware import Spec, parse_spec

    spec = parse_spec(text)
    if spec.scheme == "ros2":
        from escort_robot.tracking.geometry import RearCamera

        cam = RearCamera.from_mount(mount)
        options = dict(spec.options)
        for key, value in (
            ("width", mount.width_px),
            ("height", mount.height_px),
            ("fx", cam.fx_px),
            ("fy", cam.fy_px),
            ("cx", cam.cx_px),
            ("cy", cam.cy_px),
        ):
            options.setdefault(f"expect_{key}", f"{value:g}")
        return Spec(scheme=spec.scheme, path=spec.path, options=options, raw=spec.raw)
    if spec.scheme != "v4l2":
        return spec
    options = dict(spec.options)
    options.setdefault("width", str(mount.width_px))
    options.setdefault("height", str(mount.height_px))
    options.setdefault("fps", f"{mount.fps:g}")
    return Spec(scheme=spec.scheme, path=spec.path, options=options, raw=spec.raw)


def _ensure_schemes() -> None:
    """Register the OpenCV, folder and RoboClaw drivers lazily, where nobody has."""
    from escort_robot.hardware import (
        base_schemes,
        camera_schemes,
        register_base_scheme,
        register_camera_scheme,
    )

    known = camera_schemes()
    for scheme in _CAMERA_SCHEMES:
        if scheme not in known:
            register_camera_scheme(
                scheme, "escort_robot.hardware.cameras.opencv_camera:open_opencv_camera"
            )
    if "folder" not in known:
        register_camera_scheme(
            "folder", "escort_robot.hardware.cameras.folder_camera:open_folder_camera"
        )
    if "roboclaw" not in base_schemes():
        register_base_scheme("roboclaw", "escort_robot.hardware.bases.roboclaw:open_roboclaw")


def _run_info(args: argparse.Namespace) -> dict[str, str]:
    return {
        "command": "run",
        "camera": args.camera,
        "base": args.base,
        "perception": args.perception,
        "model": str(args.model or ""),
        "venue": str(args.venue or ""),
        "robot": str(args.robot or ""),
    }
