"""The size of a YOLOS backbone, and how to read it from a Hugging Face config.json."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

# Activations Hugging Face names in config.json that we implement exactly.
SUPPORTED_ACTIVATIONS = ("gelu", "gelu_new", "gelu_pytorch_tanh", "relu")

# YolosConfig's defaults: a key config.json leaves out means this value (transformers
# writes only what differs from them in some versions).
_HF_DEFAULTS: dict[str, Any] = {
    "hidden_size": 768,
    "num_hidden_layers": 12,
    "num_attention_heads": 12,
    "intermediate_size": 3072,
    "hidden_act": "gelu",
    "layer_norm_eps": 1e-12,
    "image_size": [512, 864],
    "patch_size": 16,
    "num_channels": 3,
    "qkv_bias": True,
    "num_detection_tokens": 100,
    "use_mid_position_embeddings": True,
    "hidden_dropout_prob": 0.0,
    "attention_probs_dropout_prob": 0.0,
}


@dataclass(frozen=True)
class YolosSpec:
    """Everything that fixes the backbone's shape. Defaults: the project's own model.

    The default is the model trained here from scratch: six layers (1.9x faster than
    twelve at 192x320 on the target CPU) and no detection tokens, because the dense
    person head on the patch tokens is what learns here (see DESIGN.md).
    """

    hidden_size: int = 192  # token width d
    num_layers: int = 6  # encoder depth
    num_heads: int = 3  # attention heads; hidden_size must divide by it
    mlp_size: int = 768  # width of each layer's MLP
    patch_size: int = 16  # square patches, pixels; also the patch-grid stride
    num_detection_tokens: int = 0  # 0: dense-only model, no detection-token path
    # The input size the position embeddings are stored for; other sizes interpolate.
    image_size_hw: tuple[int, int] = (192, 320)
    num_labels: int = 1  # object classes, without the extra no-object class
    person_class_index: int = 0  # which of the num_labels is "person"
    layer_norm_eps: float = 1e-12  # YOLOS's value
    use_mid_position_embeddings: bool = False  # YOLOS-S/B add them after every layer
    hidden_act: str = "gelu"
    qkv_bias: bool = True
    num_channels: int = 3
    dropout: float = 0.0  # after the embeddings and every residual branch
    attention_dropout: float = 0.0
    # 0: YOLOS's patch projection alone. W > 0: a convolutional stem beside it (W, 2W,
    # 4W channels at strides 2, 4, 8, then hidden_size at 16) whose output is added to
    # the projection's; its stride-8 map goes to the dense head (small people).
    conv_stem_width: int = 0

    def __post_init__(self) -> None:
        for name in ("hidden_size", "num_layers", "num_heads", "mlp_size", "patch_size"):
            _require(name, getattr(self, name), getattr(self, name) >= 1, "an integer >= 1")
        _require("num_labels", self.num_labels, self.num_labels >= 1, "an integer >= 1")
        _require("num_channels", self.num_channels, self.num_channels >= 1, "an integer >= 1")
        _require(
            "num_detection_tokens",
            self.num_detection_tokens,
            self.num_detection_tokens >= 0,
            "an integer >= 0",
        )
        _require(
            "hidden_size",
            self.hidden_size,
            self.hidden_size % self.num_heads == 0,
            f"a multiple of num_heads={self.num_heads}",
        )
        h, w = self.image_size_hw
        _require(
            "image_size_hw",
            self.image_size_hw,
            h >= self.patch_size and w >= self.patch_size,
            f"both sides >= patch_size={self.patch_size}",
        )
        _require(
            "person_class_index",
            self.person_class_index,
            0 <= self.person_class_index < self.num_labels,
            f"in [0, num_labels={self.num_labels})",
        )
        _require(
            "hidden_act",
            self.hidden_act,
            self.hidden_act in SUPPORTED_ACTIVATIONS,
            f"one of {SUPPORTED_ACTIVATIONS}",
        )
        _require(
            "conv_stem_width",
            self.conv_stem_width,
            self.conv_stem_width >= 0 and (self.conv_stem_width == 0 or self.patch_size == 16),
            "an integer >= 0 (> 0 only with patch_size 16: the stem halves the size four times)",
        )
        _require("layer_norm_eps", self.layer_norm_eps, self.layer_norm_eps > 0, "a number > 0")
        for name in ("dropout", "attention_dropout"):
            value = getattr(self, name)
            _require(name, value, 0.0 <= value < 1.0, "in [0, 1)")

    @property
    def fine_channels(self) -> int:
        """Channels of the stride-8 map the stem hands the dense head (0: no stem)."""
        return 4 * self.conv_stem_width

    @property
    def grid_hw(self) -> tuple[int, int]:
        """Patch grid the stored position embeddings describe."""
        return (self.image_size_hw[0] // self.patch_size, self.image_size_hw[1] // self.patch_size)

    @property
    def num_position_embeddings(self) -> int:
        gh, gw = self.grid_hw
        return 1 + gh * gw + self.num_detection_tokens

    @classmethod
    def yolos_tiny(cls) -> YolosSpec:
        """The published hustvl/yolos-tiny shape (its config.json is authoritative)."""
        return cls(
            hidden_size=192,
            num_layers=12,
            num_heads=3,
            mlp_size=768,
            patch_size=16,
            num_detection_tokens=100,
            image_size_hw=(800, 1333),
            num_labels=91,
            person_class_index=1,
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["image_size_hw"] = list(self.image_size_hw)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> YolosSpec:
        """Our own JSON form; unknown keys are an error (a typo must not pass silently)."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"YolosSpec: unknown key {unknown[0]!r}; allowed: {sorted(known)}")
        values = dict(data)
        if "image_size_hw" in values:
            values["image_size_hw"] = _pair("image_size_hw", values["image_size_hw"])
        return cls(**values)

    @classmethod
    def from_hf_config(
        cls, config: Mapping[str, Any], person_class_index: int | None = None
    ) -> YolosSpec:
        """A spec from a Hugging Face YOLOS config.json.

        The person class is the label named "person" in ``id2label`` (1 for COCO) unless
        ``person_class_index`` overrides it; a config with neither is refused, because
        EscortE keeps only person detections.
        """
        model_type = config.get("model_type", "yolos")
        if model_type != "yolos":
            raise ValueError(f"config.json: model_type is {model_type!r}, expected 'yolos'")
        c = {**_HF_DEFAULTS, **config}
        patch = c["patch_size"]
        if isinstance(patch, list | tuple):
            if len(patch) != 2 or patch[0] != patch[1]:
                raise ValueError(f"config.json: patch_size {patch} must be square")
            patch = patch[0]
        id2label = config.get("id2label")
        if isinstance(id2label, Mapping) and id2label:
            num_labels = len(id2label)
            names = {int(k): str(v).lower() for k, v in id2label.items()}
            found = [i for i, n in sorted(names.items()) if n == "person"]
        else:
            num_labels = int(config.get("num_labels", 2))  # PretrainedConfig's default
            found = []
        if person_class_index is None:
            if not found:
                raise ValueError(
                    "config.json: no label named 'person' in id2label; "
                    "pass person_class_index= to say which class is a person"
                )
            person_class_index = found[0]
        return cls(
            hidden_size=int(c["hidden_size"]),
            num_layers=int(c["num_hidden_layers"]),
            num_heads=int(c["num_attention_heads"]),
            mlp_size=int(c["intermediate_size"]),
            patch_size=int(patch),
            num_detection_tokens=int(c["num_detection_tokens"]),
            image_size_hw=_pair("image_size", c["image_size"]),
            num_labels=num_labels,
            person_class_index=person_class_index,
            layer_norm_eps=float(c["layer_norm_eps"]),
            use_mid_position_embeddings=bool(c["use_mid_position_embeddings"]),
            hidden_act=str(c["hidden_act"]),
            qkv_bias=bool(c["qkv_bias"]),
            num_channels=int(c["num_channels"]),
            dropout=float(c["hidden_dropout_prob"]),
            attention_dropout=float(c["attention_probs_dropout_prob"]),
        )


def _pair(name: str, value: Any) -> tuple[int, int]:
    if isinstance(value, int):
        return (value, value)
    if isinstance(value, list | tuple) and len(value) == 2:
        return (int(value[0]), int(value[1]))
    raise ValueError(f"{name}: {value!r} is not an integer or a [height, width] pair")


def _require(name: str, value: object, ok: bool, allowed: str) -> None:
    if not ok:
        raise ValueError(f"YolosSpec.{name} = {value!r}: must be {allowed}")
