"""From the harness's per-frame records to the table {method: metrics} (one JSON)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from escort_robot.evaluation.harness import Records
from escort_robot.evaluation.metrics import (
    class_average_precision,
    inference_time_s,
    joint_precision,
)
from escort_robot.training.metrics import action_precision, average_precision, reid_precision
from escort_robot.training.reid import ReidScores

REID_METHODS = ("escorte", "escorte_gated", "histogram_reid")
ACTION_METHODS = ("escorte", "box_rule_action", "gru_action")
# Which measured times make up t_r (per frame) and t_a (per window) of each method.
TIMES = {
    "escorte": (("network", "escorte_reid"), "escorte_action"),
    "escorte_gated": (("network", "escorte_gated_reid"), "escorte_action"),
    "histogram_reid": (("network", "histogram_reid_reid"), "escorte_action"),
    "box_rule_action": (("network", "escorte_reid"), "box_rule_action_action"),
    "gru_action": (("network", "escorte_reid"), "gru_action_action"),
}


def _median(values: list[float] | None) -> float:
    return float(np.median(values)) if values else float("nan")


def _clean(value: Any) -> Any:
    """JSON has no NaN: a metric without data is null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def _reid(rec: Records, method: str) -> dict[str, Any]:
    r = reid_precision(rec.reid.get(method, []))
    out: dict[str, Any] = {
        "reid_precision": r.precision,
        "reid_frames": r.frames,
        "reid_wrong_person": r.wrong_person,
        "reid_missed": r.missed,
        "reid_correct_absent": r.correct_absent,
    }
    nearest = rec.nearest.get(method)
    if nearest:
        scores = ReidScores(
            nearest_distance=np.array([n[0] for n in nearest], dtype=np.float64),
            nearest_is_escortee=np.array([n[1] for n in nearest], dtype=bool),
            escortee_seen=np.array([n[2] for n in nearest], dtype=bool),
            lookalike_seen=np.zeros(len(nearest), dtype=bool),  # not tracked by eval
        )
        threshold, best = scores.best_threshold()
        out["reid_precision_oracle_threshold"] = best  # threshold chosen on this split
        out["oracle_threshold"] = threshold
        out["rank1"] = scores.rank1()
    return out


def _action(rec: Records, method: str) -> dict[str, Any]:
    items = rec.action.get(method, [])
    if not items:
        return {"action_windows": 0, "action_missing": rec.action_missing.get(method, 0)}
    probs = np.array([p for p, _ in items])
    labels = np.array([y for _, y in items])
    result = action_precision(torch.as_tensor(probs.argmax(1)), torch.as_tensor(labels))
    ap = class_average_precision(probs, labels)
    return {
        "action_mean_precision": result.mean_precision,
        "action_precision": result.per_class_precision,
        "action_recall": result.per_class_recall,
        "action_accuracy": result.accuracy,
        "action_map": ap.mean,
        "action_ap": ap.per_class,
        "action_windows": len(items),
        "action_missing": rec.action_missing.get(method, 0),
        "confusion": result.confusion.tolist(),
    }


def _timing(rec: Records, method: str, window: int, fps: float) -> dict[str, Any]:
    per_frame, per_window = TIMES[method]
    t_r = sum(_median(rec.times.get(k)) for k in per_frame)
    t_a = _median(rec.times.get(per_window))
    t_i = inference_time_s(t_r, t_a, window, fps) if math.isfinite(t_r + t_a) else float("nan")
    return {
        "t_r_s": t_r,
        "t_a_s": t_a,
        "inference_time_s": t_i,  # the paper's equation, as printed
        "streaming_latency_s": t_r + t_a,  # last frame's capture -> its action, online
        "window": window,
        "fps": fps,
    }


def summarise(rec: Records, window: int = 60, fps: float = 30.0) -> dict[str, Any]:
    """The table {method: metrics} and what it was computed on."""
    table: dict[str, dict[str, Any]] = {}
    methods = [m for m in TIMES if m in rec.joint or m in rec.reid or m in rec.action]
    for method in methods:
        row: dict[str, Any] = {}
        if method == "escorte":
            ap = average_precision(rec.detections, rec.truths)
            row["detection_ap50"] = ap.ap
            row["detection_max_recall"] = ap.max_recall
        if method in REID_METHODS:
            row.update(_reid(rec, method))
        if method in ACTION_METHODS:
            row.update(_action(rec, method))
        row.update(joint_precision(rec.joint.get(method, [])))
        row.update(_timing(rec, method, window, fps))
        table[method] = row
    return _clean(
        {
            "table": table,
            "sequences": rec.sequences,
            "frames": rec.frames,
            "skipped_sequences": rec.skipped_sequences,
        }
    )
