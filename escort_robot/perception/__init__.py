"""Perception: the EscortE network (YOLOS backbone, dense person head, ReID, action head).

Torch lives here and below, and in the associator that matches the people perception
finds against the track (``escort_robot.tracking.associator``, on their embeddings).
"""

from escort_robot.perception.action_head import (
    ActionHead,
    ActionHeadOutput,
    ActionHeadSpec,
    ActionStream,
)
from escort_robot.perception.box_features import (
    PersonFeatureSpec,
    TokenPeople,
    colour_descriptor,
    people_from_tokens,
    person_vectors,
    pool_box_tokens,
)
from escort_robot.perception.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from escort_robot.perception.dense_head import (
    DenseDetections,
    DenseHeadSpec,
    DenseLoss,
    DenseOutput,
    DensePersonHead,
    DenseTargets,
    decode_maps,
    dense_loss,
    encode_targets,
    focal_heatmap_loss,
    giou_box_loss,
)
from escort_robot.perception.export import (
    ModelParts,
    assemble_model_dir,
    random_parts,
    read_model_dir,
    write_model_dir,
)
from escort_robot.perception.losses import DetectionTarget, SetLoss, SetLossWeights, set_loss
from escort_robot.perception.onnx_backend import export_model_dir, export_onnx
from escort_robot.perception.pipeline import (
    EscortPerception,
    FrameDetections,
    FrameTiming,
    PipelineConfig,
)
from escort_robot.perception.reid import (
    DEFAULT_THRESHOLD,
    ReidHead,
    ReidHeadSpec,
    ReidMatch,
    SubjectMatcher,
    batch_hard_triplet_loss,
    choose_reference_person,
    triplet_loss,
)
from escort_robot.perception.yolos import (
    YolosBackbone,
    YolosOutput,
    interpolate_position_embeddings,
    normalise_pixels,
)
from escort_robot.perception.yolos_spec import YolosSpec

__all__ = [
    "DEFAULT_THRESHOLD",
    "ActionHead",
    "ActionHeadOutput",
    "ActionHeadSpec",
    "ActionStream",
    "CheckpointError",
    "DenseDetections",
    "DenseHeadSpec",
    "DenseLoss",
    "DenseOutput",
    "DensePersonHead",
    "DenseTargets",
    "DetectionTarget",
    "EscortPerception",
    "FrameDetections",
    "FrameTiming",
    "ModelParts",
    "PersonFeatureSpec",
    "PipelineConfig",
    "ReidHead",
    "ReidHeadSpec",
    "ReidMatch",
    "SetLoss",
    "SetLossWeights",
    "SubjectMatcher",
    "TokenPeople",
    "YolosBackbone",
    "YolosOutput",
    "YolosSpec",
    "assemble_model_dir",
    "batch_hard_triplet_loss",
    "choose_reference_person",
    "colour_descriptor",
    "decode_maps",
    "dense_loss",
    "encode_targets",
    "export_model_dir",
    "export_onnx",
    "focal_heatmap_loss",
    "giou_box_loss",
    "interpolate_position_embeddings",
    "load_checkpoint",
    "normalise_pixels",
    "people_from_tokens",
    "person_vectors",
    "pool_box_tokens",
    "random_parts",
    "read_model_dir",
    "save_checkpoint",
    "set_loss",
    "triplet_loss",
    "write_model_dir",
]
