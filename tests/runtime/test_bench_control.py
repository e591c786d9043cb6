"""`bench control`: what it times, and that frames reach the tracker through the hand-off."""

from __future__ import annotations

import gc

from escort_robot.runtime.bench_control import bench_control


def test_bench_control_times_ticks_and_hand_offs_separately() -> None:
    result = bench_control(duration_s=0.6, rate_hz=100.0)
    assert 50 <= result["ticks"] <= 62
    assert result["tick_p50_us"] > 0.0 and result["tick_p99_us"] >= result["tick_p50_us"]
    # 30 fps for 0.6 s, each handed in 30 ms after capture: ~17 frames, nearly all
    # fused in the hand-off (the first can come before the poses cover it).
    assert 14 <= result["handoffs"] <= 19
    assert result["observations_fused"] == result["handoffs"]
    assert result["observations_fused_by_tick"] <= 1
    assert result["handoff_p50_us"] > 0.0
    assert set(result["goals"]) >= {"tick_p99_us", "tick_p99_met"}
    assert gc.isenabled()  # the loop's collection in the slack is undone at its end
