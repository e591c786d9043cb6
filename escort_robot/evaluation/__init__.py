"""Evaluation: EscortE and its baselines on a labelled split, in one harness.

``escort-robot eval --data DIR --model DIR --json OUT`` runs :func:`evaluate`; the
metrics and methods are described in docs/evaluation.md.
"""

from escort_robot.evaluation.baselines import (
    BoxRuleAction,
    GruActionHead,
    GruActionSpec,
    GruTrainConfig,
    HistogramReidentifier,
    load_gru_action,
    save_gru_action,
    train_gru_action,
)
from escort_robot.evaluation.evaluate import evaluate, prepare_gru
from escort_robot.evaluation.harness import EvalConfig, Records, TrackedBox, run_split
from escort_robot.evaluation.metrics import (
    JointFrame,
    MapResult,
    class_average_precision,
    inference_time_s,
    joint_precision,
    truth_index,
)
from escort_robot.evaluation.plots import plot_confusions
from escort_robot.evaluation.summary import summarise

__all__ = [
    "BoxRuleAction",
    "EvalConfig",
    "GruActionHead",
    "GruActionSpec",
    "GruTrainConfig",
    "HistogramReidentifier",
    "JointFrame",
    "MapResult",
    "Records",
    "TrackedBox",
    "class_average_precision",
    "evaluate",
    "inference_time_s",
    "joint_precision",
    "load_gru_action",
    "plot_confusions",
    "prepare_gru",
    "run_split",
    "save_gru_action",
    "summarise",
    "train_gru_action",
    "truth_index",
]
