"""Model folders: what `EscortPerception.load` reads, and how trained parts become one.

Layout (docs/model-format.md)::

    MODEL/
      model.json                   what the folder holds (below)
      backbone.safetensors   + .json   kind "yolos_backbone"     (YolosBackbone.save)
      dense_head.safetensors + .json   kind "dense_person_head"  (absent: token path)
      reid_head.safetensors  + .json   kind "reid_head": spec, features, threshold
      action_head.safetensors + .json  kind "action_head": spec, features
      frame.onnx, action.onnx          optional, written by `escort-robot export`
      frame.int8.onnx, action.int8.onnx  optional, dynamic int8

The part files are exactly what `escort-robot train` writes into its best/ folders,
so a model folder is assembled by copying them (:func:`assemble_model_dir`).
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import torch

from escort_robot.perception.action_head import ActionHead, ActionHeadSpec
from escort_robot.perception.box_features import PersonFeatureSpec
from escort_robot.perception.checkpoint import (
    CheckpointError,
    config_path_for,
    load_checkpoint,
    read_config,
    save_checkpoint,
)
from escort_robot.perception.dense_head import DenseHeadSpec, DensePersonHead
from escort_robot.perception.real_detector import DEFAULT_REAL_DETECTOR, RealDetectorSpec
from escort_robot.perception.reid import DEFAULT_THRESHOLD, ReidHead, ReidHeadSpec
from escort_robot.perception.yolos import YolosBackbone
from escort_robot.perception.yolos_spec import YolosSpec

MODEL_FILE = "model.json"
MODEL_FORMAT = "escort-robot-model"
MODEL_FORMAT_VERSION = 1
PART_FILES = {
    "backbone": "backbone.safetensors",
    "dense_head": "dense_head.safetensors",
    "reid_head": "reid_head.safetensors",
    "action_head": "action_head.safetensors",
}
ONNX_FILES = {
    "frame": "frame.onnx",
    "action": "action.onnx",
    "frame_int8": "frame.int8.onnx",
    "action_int8": "action.int8.onnx",
}


@dataclass
class ModelParts:
    """Everything the per-frame pipeline runs; one model folder in memory."""

    backbone: YolosBackbone
    dense_head: DensePersonHead | None  # None: detect with YOLOS's detection tokens
    reid_head: ReidHead
    reid_features: PersonFeatureSpec  # person vectors the ReID head expects (dense path)
    action_head: ActionHead
    action_features: PersonFeatureSpec
    reid_threshold: float = DEFAULT_THRESHOLD  # calibrated on dev by training
    input_size_hw: tuple[int, int] | None = None  # None: the backbone's native size
    onnx: dict[str, Path] = field(default_factory=dict)  # ONNX_FILES key -> file
    # The fetched real-image detector fused with the dense head (None: dense head alone).
    real_detector: RealDetectorSpec | None = None

    def __post_init__(self) -> None:
        if self.input_size_hw is None:
            self.input_size_hw = self.backbone.spec.image_size_hw
        h, w = self.input_size_hw
        p = self.backbone.spec.patch_size
        if h % p or w % p:
            raise ValueError(f"input size {h}x{w} px must be a multiple of the {p} px patch")
        if self.dense_head is not None:
            fine = self.backbone.spec.fine_channels
            if self.dense_head.spec.fine_channels not in (0, fine):
                raise ValueError(
                    f"dense head reads {self.dense_head.spec.fine_channels} stem channels, "
                    f"the backbone's stem gives {fine}"
                )
        if self.reid_features.use_ego:
            raise ValueError("ReID features cannot use ego (the robot's speed is no identity)")
        d = self.person_vector_size()
        if self.reid_head.spec.input_size != d:
            raise ValueError(f"ReID head takes {self.reid_head.spec.input_size}, vectors are {d}")
        d_action = self.person_vector_size(self.action_features)
        if self.action_head.spec.input_size != d_action:
            raise ValueError(
                f"action head takes {self.action_head.spec.input_size}, vectors are {d_action}"
            )

    @property
    def detection(self) -> str:
        return "dense" if self.dense_head is not None else "tokens"

    def person_vector_size(self, features: PersonFeatureSpec | None = None) -> int:
        if self.dense_head is None:
            return self.backbone.spec.hidden_size  # the paper's detection-token vectors
        return (features or self.reid_features).vector_size(self.backbone.spec.hidden_size)

    def input_hw(self) -> tuple[int, int]:
        assert self.input_size_hw is not None
        return self.input_size_hw


# --- JSON forms -----------------------------------------------------------------------------


def features_to_json(spec: PersonFeatureSpec) -> dict[str, Any]:
    d = asdict(spec)
    d["token_samples_hw"] = list(spec.token_samples_hw)
    d["colour_samples_hw"] = list(spec.colour_samples_hw)
    return d


def features_from_json(data: Any, where: Path) -> PersonFeatureSpec:
    if not isinstance(data, dict):
        raise CheckpointError(where, "'features' must be an object")
    known = {f.name for f in fields(PersonFeatureSpec)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise CheckpointError(where, f"features: unknown key {unknown[0]!r}")
    values = dict(data)
    for key in ("token_samples_hw", "colour_samples_hw"):
        if key in values:
            values[key] = tuple(values[key])
    try:
        return PersonFeatureSpec(**values)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(where, f"bad features ({exc})") from exc


def _part_config(path: Path, kind: str) -> dict[str, Any]:
    config = read_config(config_path_for(path))
    if config.get("kind") != kind or not isinstance(config.get("spec"), dict):
        raise CheckpointError(
            path, f"configuration is not a {kind!r} (kind {config.get('kind')!r})"
        )
    return config


def _build(path: Path, make: Any, spec: dict[str, Any]) -> Any:
    try:
        return make(**spec)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(path, f"bad spec in configuration ({exc})") from exc


# --- reading and writing folders ------------------------------------------------------------


def read_model_dir(folder: Path | str) -> ModelParts:
    """Load a model folder; every problem is a CheckpointError naming the file."""
    root = Path(folder)
    meta_path = root / MODEL_FILE
    meta = read_config(meta_path)
    if meta.get("format") != MODEL_FORMAT:
        raise CheckpointError(meta_path, f"format is {meta.get('format')!r}, not {MODEL_FORMAT!r}")
    if meta.get("format_version") != MODEL_FORMAT_VERSION:
        raise CheckpointError(meta_path, f"format_version {meta.get('format_version')!r}")
    parts = meta.get("parts")
    if not isinstance(parts, dict):
        raise CheckpointError(meta_path, "'parts' must map part names to files")
    for name in ("backbone", "reid_head", "action_head"):
        if name not in parts:
            raise CheckpointError(meta_path, f"parts: {name!r} is missing")
    backbone = YolosBackbone.load(root / parts["backbone"]).eval()
    dense_head = None
    if parts.get("dense_head"):
        path = root / parts["dense_head"]
        config = _part_config(path, "dense_person_head")
        dense_head = DensePersonHead(_build(path, DenseHeadSpec, config["spec"]))
        load_checkpoint(path, dense_head)
    path = root / parts["reid_head"]
    config = _part_config(path, "reid_head")
    reid_head = ReidHead(_build(path, ReidHeadSpec, config["spec"]))
    load_checkpoint(path, reid_head)
    reid_features = features_from_json(config.get("features", {}), path)
    threshold = float(config.get("threshold", DEFAULT_THRESHOLD))
    path = root / parts["action_head"]
    config = _part_config(path, "action_head")
    action_head = ActionHead(_build(path, ActionHeadSpec, config["spec"]))
    load_checkpoint(path, action_head)
    action_features = features_from_json(config.get("features", {}), path)
    size = meta.get("input_size_hw")
    onnx = {k: root / v for k, v in dict(meta.get("onnx", {})).items() if k in ONNX_FILES}
    real_detector = None
    if meta.get("real_detector") is not None:
        try:
            real_detector = RealDetectorSpec.from_json(meta["real_detector"])
        except (TypeError, ValueError) as exc:
            raise CheckpointError(meta_path, f"real_detector: {exc}") from exc
    try:
        return ModelParts(
            backbone=backbone,
            dense_head=dense_head.eval() if dense_head is not None else None,
            reid_head=reid_head.eval(),
            reid_features=reid_features,
            action_head=action_head.eval(),
            action_features=action_features,
            reid_threshold=threshold,
            input_size_hw=(int(size[0]), int(size[1])) if size else None,
            onnx=onnx,
            real_detector=real_detector,
        )
    except ValueError as exc:
        raise CheckpointError(meta_path, str(exc)) from exc


def write_model_dir(folder: Path | str, parts: ModelParts) -> Path:
    """Save every part and model.json; returns model.json's path."""
    root = Path(folder)
    root.mkdir(parents=True, exist_ok=True)
    parts.backbone.save(root / PART_FILES["backbone"])
    names = {"backbone": PART_FILES["backbone"]}
    if parts.dense_head is not None:
        spec = asdict(parts.dense_head.spec)
        save_checkpoint(
            root / PART_FILES["dense_head"],
            parts.dense_head,
            {"kind": "dense_person_head", "spec": spec},
        )
        names["dense_head"] = PART_FILES["dense_head"]
    save_checkpoint(
        root / PART_FILES["reid_head"],
        parts.reid_head,
        {
            "kind": "reid_head",
            "spec": asdict(parts.reid_head.spec),
            "features": features_to_json(parts.reid_features),
            "threshold": float(parts.reid_threshold),
            "backbone_hidden_size": parts.backbone.spec.hidden_size,
        },
    )
    save_checkpoint(
        root / PART_FILES["action_head"],
        parts.action_head,
        {
            "kind": "action_head",
            "spec": asdict(parts.action_head.spec),
            "features": features_to_json(parts.action_features),
        },
    )
    names["reid_head"] = PART_FILES["reid_head"]
    names["action_head"] = PART_FILES["action_head"]
    return _write_meta(root, parts, names)


def _write_meta(root: Path, parts: ModelParts, names: dict[str, str]) -> Path:
    onnx = {k: p.name for k, p in parts.onnx.items() if p.parent.resolve() == root.resolve()}
    meta = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "input_size_hw": list(parts.input_hw()),
        "detection": parts.detection,
        "parts": names,
        "onnx": onnx,
    }
    if parts.real_detector is not None:
        meta["real_detector"] = asdict(parts.real_detector)
    path = root / MODEL_FILE
    path.write_text(json.dumps(meta, indent=2) + "\n")
    return path


def assemble_model_dir(
    out: Path | str,
    detector_dir: Path | str,
    reid_dir: Path | str,
    action_dir: Path | str,
    input_size_hw: tuple[int, int] | None = None,
) -> Path:
    """A model folder from three training runs (each folder, or its best/ subfolder).

    A dense-head detector fuses the real-image detector as the shipped model does (the
    detector folder's own ``real_detector`` when it is a model folder with one, else the
    defaults; a venue turns it off with ``perception.real_detector: off``)."""
    root = Path(out)
    sources = {
        "backbone": Path(detector_dir),
        "dense_head": Path(detector_dir),
        "reid_head": Path(reid_dir),
        "action_head": Path(action_dir),
    }
    root.mkdir(parents=True, exist_ok=True)
    names = {}
    for part, folder in sources.items():
        file = PART_FILES[part]
        found = next((f / file for f in (folder / "best", folder) if (f / file).is_file()), None)
        if found is None:
            if part == "dense_head":
                continue  # token-path detector
            raise CheckpointError(folder, f"no {file} here or in {folder / 'best'}")
        for src in (found, config_path_for(found)):
            shutil.copyfile(src, root / src.name)
        names[part] = file
    meta: dict[str, Any] = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "parts": names,
    }
    if "dense_head" in names:
        real = _real_detector_of(Path(detector_dir)) or DEFAULT_REAL_DETECTOR
        meta["real_detector"] = asdict(real)
    if input_size_hw is not None:
        meta["input_size_hw"] = list(input_size_hw)
    (root / MODEL_FILE).write_text(json.dumps(meta, indent=2) + "\n")
    parts = read_model_dir(root)  # validates that the three fit together
    return _write_meta(root, parts, names)


def _real_detector_of(folder: Path) -> RealDetectorSpec | None:
    """The ``real_detector`` of a model folder's model.json (None: not one, or none)."""
    path = folder / MODEL_FILE
    if not path.is_file():
        return None
    meta = read_config(path)
    data = meta.get("real_detector")
    if data is None:
        return None
    try:
        return RealDetectorSpec.from_json(data)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(path, f"real_detector: {exc}") from exc


def random_parts(
    spec: YolosSpec | None = None,
    input_size_hw: tuple[int, int] | None = None,
    dense: bool = True,
    features: PersonFeatureSpec | None = None,
    window: int = 60,
    seed: int = 0,
    action_features: PersonFeatureSpec | None = None,
) -> ModelParts:
    """Random weights of a given shape: tests and benchmarks (the default: our model's).
    ``action_features`` default to ``features``."""
    torch.manual_seed(seed)
    backbone = YolosBackbone.from_config(spec or YolosSpec(), seed=seed).eval()
    d = backbone.spec.hidden_size
    head = DensePersonHead(
        DenseHeadSpec(
            in_size=d,
            patch_size=backbone.spec.patch_size,
            fine_channels=backbone.spec.fine_channels,
        )
    )
    features = features or PersonFeatureSpec()
    action_features = action_features or features
    d_person = features.vector_size(d) if dense else d
    d_action = action_features.vector_size(d) if dense else d
    return ModelParts(
        backbone=backbone,
        dense_head=head.eval() if dense else None,
        reid_head=ReidHead(ReidHeadSpec(input_size=d_person)).eval(),
        reid_features=features,
        action_head=ActionHead(ActionHeadSpec(input_size=d_action, window=window)).eval(),
        action_features=action_features,
        input_size_hw=input_size_hw,
    )
