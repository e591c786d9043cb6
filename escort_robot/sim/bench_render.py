"""How fast the renderer is on one core, so rendering never holds training up.

``bench_render()`` renders the same busy mall scene (a crowd of 10 plus two look-alikes
around the escortee) at each size with OpenCV (and torch, if loaded) limited to one
thread, and times the ``Renderer.render`` calls only (world stepping excluded).
The goal is >= 200 fps at 320x192 (``fps``: frames over total time; ``goal.met`` uses
it; ``fps_median_frame`` is 1 / median frame time, for shared machines).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from escort_robot.world.camera import PinholeCamera
from escort_robot.world.render import Renderer
from escort_robot.world.sequences import StandInRobot
from escort_robot.world.venue import Venue
from escort_robot.world.world import CrowdSpec, EscortScript, Segment, World

GOAL_FPS_320x192 = 200.0


def _machine() -> dict[str, object]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "opencv": cv2.__version__,
        "numpy": np.__version__,
    }


def _bench_size(width: int, height: int, frames: int, seed: int, crowd: int) -> dict[str, object]:
    venue = Venue.generate(seed, "mall")
    script = EscortScript(
        (Segment("follow", 4.0), Segment("lag", 3.0, 0.5), Segment("follow", 60.0))
    )
    world = World(
        venue,
        script=script,
        crowd=CrowdSpec(count=crowd, lookalikes=2, seed=seed),
        seed=seed,
        escortee_identity=7,
        robot_start_s_m=15.0,
    )
    robot = StandInRobot(venue.route, 15.0, 1.0, speed_mps=1.0)
    renderer = Renderer(PinholeCamera().scaled(width, height), venue)
    rng = np.random.default_rng(seed)
    dt = 1.0 / 30.0
    for _ in range(60):  # walk into the scene before timing
        robot.step(dt, world)
        world.step(dt, robot.pose, robot.speed_mps)
    renderer.render(world, robot.pose, robot.speed_mps, rng)  # warm caches
    times: list[float] = []
    visible: list[int] = []
    for _ in range(frames):
        t0 = time.perf_counter()
        _, labels = renderer.render(world, robot.pose, robot.speed_mps, rng, robot.yaw_rate_radps)
        times.append(time.perf_counter() - t0)
        visible.append(len(labels.visible_people))
        robot.step(dt, world)
        world.step(dt, robot.pose, robot.speed_mps)
    times_ms = sorted(1e3 * t for t in times)
    return {
        "width_px": width,
        "height_px": height,
        "frames": frames,
        "fps": round(frames / sum(times), 1),
        # The median frame is robust to the scheduler stealing the core on a shared box.
        "fps_median_frame": round(1e3 / times_ms[len(times_ms) // 2], 1),
        "ms_per_frame_mean": round(statistics.fmean(times_ms), 3),
        "ms_per_frame_p50": round(times_ms[len(times_ms) // 2], 3),
        "ms_per_frame_p95": round(times_ms[min(len(times_ms) - 1, int(0.95 * len(times_ms)))], 3),
        "people_in_world": len(world.people),
        "people_visible_mean": round(statistics.fmean(visible), 2),
    }


def bench_render(
    sizes: tuple[tuple[int, int], ...] = ((320, 192), (1280, 720)),
    frames: int = 300,
    seed: int = 0,
    crowd: int = 10,
) -> dict[str, object]:
    """Frames per second of ``Renderer.render`` at each (width, height), one thread."""
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    old_cv = cv2.getNumThreads()
    cv2.setNumThreads(1)
    torch = sys.modules.get("torch")
    old_torch = torch.get_num_threads() if torch is not None else None
    if torch is not None:
        torch.set_num_threads(1)
    try:
        results = [_bench_size(w, h, frames, seed, crowd) for w, h in sizes]
    finally:
        cv2.setNumThreads(old_cv)
        if torch is not None and old_torch is not None:
            torch.set_num_threads(old_torch)
    small = next((r for r in results if (r["width_px"], r["height_px"]) == (320, 192)), None)
    return {
        "benchmark": "render",
        "threads": 1,
        "results": results,
        "goal": {
            "fps_at_320x192": GOAL_FPS_320x192,
            "met": None if small is None else bool(float(small["fps"]) >= GOAL_FPS_320x192),  # type: ignore[arg-type]
        },
        "machine": _machine(),
    }


def write_bench_json(path: str | Path, result: dict[str, object]) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return out
