"""YOLOS: a ViT whose sequence is [CLS, patch tokens, detection tokens] (Fang et al. 2021).

Our own compact implementation. Module names mirror Hugging Face's
``YolosForObjectDetection`` (``vit.embeddings.cls_token``,
``vit.encoder.layer.N.attention.attention.query``, ``class_labels_classifier.layers.N``,
...), so a published checkpoint loads unchanged and a state dict of ours loads there.

One forward pass gives both paths EscortE uses:

- detection tokens -> class logits and boxes (the paper's path, exact for published
  weights);
- the patch-token grid -> the dense person head and box-pooled person vectors (the
  path that learns from scratch here, see DESIGN.md).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from escort_robot.perception.checkpoint import (
    CheckpointError,
    load_checkpoint,
    load_state_into,
    read_config,
    read_state,
    save_checkpoint,
)
from escort_robot.perception.yolos_spec import YolosSpec

# YolosImageProcessor's normalisation (ImageNet statistics), RGB order.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
CHECKPOINT_KIND = "yolos_backbone"
_MID_KEY = "vit.encoder.mid_position_embeddings"
_HF5_MID_KEY = "vit.encoder.interpolation.mid_position_embeddings"


def normalise_pixels(images_rgb01: torch.Tensor) -> torch.Tensor:
    """[B,3,H,W] RGB in [0, 1] -> the normalised pixels the backbone expects."""
    mean = images_rgb01.new_tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = images_rgb01.new_tensor(IMAGENET_STD).view(1, 3, 1, 1)
    return (images_rgb01 - mean) / std


def interpolate_position_embeddings(
    pos: torch.Tensor, grid_hw: tuple[int, int], new_grid_hw: tuple[int, int], num_det: int
) -> torch.Tensor:
    """Resize the patch part of [..., 1 + gh*gw + num_det, d] to a new patch grid.

    Exactly Hugging Face's InterpolateInitial/MidPositionEmbeddings: the CLS and
    detection-token entries are kept as they are, the patch entries are viewed as a
    [d, gh, gw] image and resized bicubically with align_corners=False (an exact
    identity when the grid does not change).
    """
    lead = pos.shape[:-2]
    d = pos.shape[-1]
    flat = pos.reshape(-1, pos.shape[-2], d)  # [N, S, d]
    n_patch = flat.shape[1] - 1 - num_det
    cls_pos = flat[:, :1]
    patch_pos = flat[:, 1 : 1 + n_patch]  # [N, gh*gw, d]
    det_pos = flat[:, 1 + n_patch :]
    patch_pos = patch_pos.transpose(1, 2).reshape(flat.shape[0], d, *grid_hw)
    patch_pos = F.interpolate(patch_pos, size=new_grid_hw, mode="bicubic", align_corners=False)
    patch_pos = patch_pos.flatten(2).transpose(1, 2)  # [N, gh'*gw', d]
    out = torch.cat((cls_pos, patch_pos, det_pos), dim=1)
    return out.reshape(*lead, out.shape[1], d)


@dataclass
class YolosOutput:
    """One forward pass. D detection tokens, C classes (+1 no-object), grid h x w."""

    logits: torch.Tensor  # [B, D, C+1]; the last class is "no object"
    pred_boxes: torch.Tensor  # [B, D, 4] (cx, cy, w, h), normalised to the input size
    det_tokens: torch.Tensor  # [B, D, d] final detection-token vectors (paper's person vectors)
    patch_tokens: torch.Tensor  # [B, h, w, d] final patch tokens as a grid
    person_class_index: int
    input_size_hw: tuple[int, int]  # pixels of the input; boxes are relative to it
    patch_size: int
    # [B, 4W, 2h, 2w]: the convolutional stem's stride-8 map (None without a stem).
    fine_features: torch.Tensor | None = None

    def person_scores(self) -> torch.Tensor:
        """[B, D] probability that each detection token is a person."""
        return self.logits.softmax(-1)[..., self.person_class_index]


class _PatchEmbeddings(nn.Module):
    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        p = spec.patch_size
        self.projection = nn.Conv2d(spec.num_channels, spec.hidden_size, kernel_size=p, stride=p)


def _conv_bn_relu(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(n_in, n_out, 3, stride=2, padding=1, bias=False),
        nn.BatchNorm2d(n_out),
        nn.ReLU(),
    )


class ConvStem(nn.Module):
    """Early convolutions beside the patch projection (Xiao et al. 2021, "Early
    convolutions help transformers see better"): stride 2, 4, 8 (the fine map) and 16,
    then a 1x1 convolution to the token width. Its last layer starts at zero, so a stem
    added to a trained backbone leaves the backbone's output unchanged at first."""

    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        w = spec.conv_stem_width
        self.fine = nn.Sequential(
            _conv_bn_relu(spec.num_channels, w),
            _conv_bn_relu(w, 2 * w),
            _conv_bn_relu(2 * w, 4 * w),
        )
        self.coarse = _conv_bn_relu(4 * w, 8 * w)
        self.to_tokens = nn.Conv2d(8 * w, spec.hidden_size, 1)

    def zero_output(self) -> None:
        nn.init.zeros_(self.to_tokens.weight)
        if self.to_tokens.bias is not None:
            nn.init.zeros_(self.to_tokens.bias)

    def forward(
        self, pixel_values: torch.Tensor, grid_hw: tuple[int, int]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (token increments [B, d, h, w], fine map [B, 4W, 2h, 2w]) on the patch grid."""
        gh, gw = grid_hw
        fine = self.fine(pixel_values)
        tokens = self.to_tokens(self.coarse(fine))
        # Sizes that are not multiples of 16: the projection floors, the stem rounds up.
        return tokens[:, :, :gh, :gw], fine[:, :, : 2 * gh, : 2 * gw]


class _Embeddings(nn.Module):
    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        d = spec.hidden_size
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.detection_tokens = nn.Parameter(torch.zeros(1, spec.num_detection_tokens, d))
        self.patch_embeddings = _PatchEmbeddings(spec)
        self.position_embeddings = nn.Parameter(torch.zeros(1, spec.num_position_embeddings, d))
        self.conv_stem = ConvStem(spec) if spec.conv_stem_width > 0 else None

    def embed(self, pixel_values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Normalised pixels -> (patch embeddings [B, d, h, w], stem's fine map or None)."""
        patches = self.patch_embeddings.projection(pixel_values)  # [B, d, h, w]
        if self.conv_stem is None:
            return patches, None
        extra, fine = self.conv_stem(pixel_values, (int(patches.shape[-2]), int(patches.shape[-1])))
        return patches + extra, fine


class _SelfAttention(nn.Module):
    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        d = spec.hidden_size
        self.num_heads = spec.num_heads
        self.dropout_p = spec.attention_dropout
        self.query = nn.Linear(d, d, bias=spec.qkv_bias)
        self.key = nn.Linear(d, d, bias=spec.qkv_bias)
        self.value = nn.Linear(d, d, bias=spec.qkv_bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, s, d = x.shape
        heads = (b, s, self.num_heads, d // self.num_heads)
        q = self.query(x).view(heads).transpose(1, 2)  # [B, heads, S, d/heads]
        k = self.key(x).view(heads).transpose(1, 2)
        v = self.value(x).view(heads).transpose(1, 2)
        p = self.dropout_p if self.training else 0.0
        out = F.scaled_dot_product_attention(q, k, v, dropout_p=p)  # softmax(qk^T/sqrt(dh)) v
        return out.transpose(1, 2).reshape(b, s, d)


class _Dense(nn.Module):
    def __init__(self, n_in: int, n_out: int) -> None:
        super().__init__()
        self.dense = nn.Linear(n_in, n_out)


class _Attention(nn.Module):
    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        self.attention = _SelfAttention(spec)
        self.output = _Dense(spec.hidden_size, spec.hidden_size)


class _Layer(nn.Module):
    """Pre-norm ViT block: x + attn(LN(x)), then x + MLP(LN(x))."""

    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        d, eps = spec.hidden_size, spec.layer_norm_eps
        self.layernorm_before = nn.LayerNorm(d, eps=eps)
        self.attention = _Attention(spec)
        self.layernorm_after = nn.LayerNorm(d, eps=eps)
        self.intermediate = _Dense(d, spec.mlp_size)
        self.output = _Dense(spec.mlp_size, d)
        self.drop = nn.Dropout(spec.dropout)
        self.act = _activation(spec.hidden_act)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.attention.attention(self.layernorm_before(x))
        x = x + self.drop(self.attention.output.dense(a))
        h = self.act(self.intermediate.dense(self.layernorm_after(x)))
        return x + self.drop(self.output.dense(h))


class _Encoder(nn.Module):
    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        self.layer = nn.ModuleList(_Layer(spec) for _ in range(spec.num_layers))
        if spec.use_mid_position_embeddings:
            # Added after every layer but the last. The published files name it
            # "vit.encoder.mid_position_embeddings"; transformers 5 renames it in memory.
            shape = (spec.num_layers - 1, 1, spec.num_position_embeddings, spec.hidden_size)
            self.mid_position_embeddings = nn.Parameter(torch.zeros(shape))


class _Vit(nn.Module):
    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        self.embeddings = _Embeddings(spec)
        self.encoder = _Encoder(spec)
        self.layernorm = nn.LayerNorm(spec.hidden_size, eps=spec.layer_norm_eps)


class _MLPHead(nn.Module):
    """DETR's prediction MLP: Linear-ReLU-Linear-ReLU-Linear."""

    def __init__(self, d: int, n_out: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList([nn.Linear(d, d), nn.Linear(d, d), nn.Linear(d, n_out)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for layer in self.layers[:-1]:
            x = F.relu(layer(x))
        return self.layers[-1](x)


class YolosBackbone(nn.Module):
    """YOLOS encoder plus its class and box heads; see the module docstring."""

    def __init__(self, spec: YolosSpec) -> None:
        super().__init__()
        self.spec = spec
        self.vit = _Vit(spec)
        if spec.num_detection_tokens > 0:
            self.class_labels_classifier = _MLPHead(spec.hidden_size, spec.num_labels + 1)
            self.bbox_predictor = _MLPHead(spec.hidden_size, 4)
        # Inference-time cache of the interpolated position embeddings, keyed by patch
        # grid (1-4 ms a frame on the target CPU). An entry is reused only while the
        # parameters are unchanged (same storage and version counter).
        self.cache_position_embeddings = True
        self._pos_cache: dict[tuple[int, int], tuple[tuple[object, ...], torch.Tensor]] = {}

    # --- construction -------------------------------------------------------------------

    @classmethod
    def from_config(cls, spec: YolosSpec | None = None, seed: int | None = None) -> YolosBackbone:
        """A randomly initialised backbone for training from scratch (ViT/DeiT init)."""
        model = cls(spec or YolosSpec())
        generator = torch.Generator().manual_seed(seed) if seed is not None else None
        for module in model.modules():
            if isinstance(module, nn.Linear | nn.Conv2d):
                _trunc_normal(module.weight, generator)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)
        emb = model.vit.embeddings
        for p in (emb.cls_token, emb.detection_tokens, emb.position_embeddings):
            _trunc_normal(p, generator)
        if model.spec.use_mid_position_embeddings:
            _trunc_normal(model.vit.encoder.mid_position_embeddings, generator)
        if emb.conv_stem is not None:
            emb.conv_stem.zero_output()
        return model

    def with_conv_stem(self, width: int, seed: int | None = None) -> YolosBackbone:
        """A copy of this backbone with a new convolutional stem of ``width`` (see
        ConvStem): every existing weight is kept and the stem adds zero at first, so
        the copy computes exactly what this one does until it is trained."""
        if self.spec.conv_stem_width:
            raise ValueError(f"the backbone already has a stem (width {self.spec.conv_stem_width})")
        spec = replace(self.spec, conv_stem_width=width)
        model = YolosBackbone.from_config(spec, seed=seed)
        missing, unexpected = model.load_state_dict(self.state_dict(), strict=False)
        if unexpected or any(not k.startswith("vit.embeddings.conv_stem.") for k in missing):
            raise ValueError(f"stem expansion: unexpected {unexpected}, missing {missing}")
        return model

    def with_depth(self, layers: int) -> YolosBackbone:
        """A copy of this backbone with only its first ``layers`` encoder layers (and
        their mid-layer position embeddings), every other weight unchanged: the start of
        a shallower, faster detector, which is then fine-tuned."""
        depth = self.spec.num_layers
        if not 1 <= layers <= depth:
            raise ValueError(f"cannot keep {layers} of the backbone's {depth} encoder layers")
        model = YolosBackbone.from_config(replace(self.spec, num_layers=layers))
        state = {}
        for key, value in self.state_dict().items():
            parts = key.split(".")
            if key.startswith("vit.encoder.layer.") and int(parts[3]) >= layers:
                continue
            if key == "vit.encoder.mid_position_embeddings":
                value = value[: layers - 1]
            state[key] = value
        model.load_state_dict(state, strict=True)
        return model

    @classmethod
    def from_pretrained(
        cls, folder: Path | str, person_class_index: int | None = None
    ) -> YolosBackbone:
        """Load a Hugging Face YOLOS folder: config.json + model.safetensors (preferred)
        or pytorch_model.bin (read with weights_only=True). Weights load unchanged;
        any missing, unexpected or mis-shaped tensor is a CheckpointError naming it."""
        root = Path(folder)
        if not root.is_dir():
            raise CheckpointError(root, "not a folder (expected config.json and weights)")
        config_file = root / "config.json"
        try:
            spec = YolosSpec.from_hf_config(read_config(config_file), person_class_index)
        except ValueError as exc:
            raise CheckpointError(config_file, str(exc)) from exc
        for name in ("model.safetensors", "pytorch_model.bin"):
            if (root / name).is_file():
                weights = root / name
                break
        else:
            raise CheckpointError(root, "no model.safetensors or pytorch_model.bin in the folder")
        state = read_state(weights)
        # transformers 5's in-memory name (a state dict saved with torch.save).
        if _HF5_MID_KEY in state and _MID_KEY not in state:
            state[_MID_KEY] = state.pop(_HF5_MID_KEY)
        model = cls(spec)
        load_state_into(model, state, weights)
        return model.eval()

    def save(self, weights_path: Path | str) -> None:
        """Our own format: safetensors + JSON spec beside it (see checkpoint.py)."""
        save_checkpoint(weights_path, self, {"kind": CHECKPOINT_KIND, "spec": self.spec.to_dict()})

    @classmethod
    def load(cls, weights_path: Path | str) -> YolosBackbone:
        """Read what :meth:`save` wrote."""
        state, config = load_checkpoint(weights_path)
        if config.get("kind") != CHECKPOINT_KIND or not isinstance(config.get("spec"), dict):
            raise CheckpointError(weights_path, f"configuration is not a {CHECKPOINT_KIND}")
        try:
            spec = YolosSpec.from_dict(config["spec"])
        except (TypeError, ValueError) as exc:
            raise CheckpointError(weights_path, f"bad spec in configuration ({exc})") from exc
        model = cls(spec)
        load_state_into(model, state, weights_path)
        return model

    # --- forward ------------------------------------------------------------------------

    def position_embeddings_for(
        self, grid_hw: tuple[int, int]
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Initial [1, S, d] and mid-layer [L-1, 1, S, d] (or None) embeddings for a grid."""
        emb = self.vit.embeddings.position_embeddings
        mid_param = (
            self.vit.encoder.mid_position_embeddings
            if self.spec.use_mid_position_embeddings
            else None
        )
        use_cache = (
            self.cache_position_embeddings
            and not torch.is_grad_enabled()
            and not torch.jit.is_tracing()
            and not torch.compiler.is_compiling()
        )
        params = [p for p in (emb, mid_param) if p is not None]
        key = tuple((p.data_ptr(), p._version, p.dtype, p.device) for p in params)
        if use_cache and grid_hw in self._pos_cache:
            cached_key, cached = self._pos_cache[grid_hw]
            if cached_key == key:
                return self._split_cached(cached)
        nd, native = self.spec.num_detection_tokens, self.spec.grid_hw
        pos = interpolate_position_embeddings(emb, native, grid_hw, nd)
        mid = (
            None
            if mid_param is None
            else interpolate_position_embeddings(mid_param, native, grid_hw, nd)
        )
        if use_cache:
            packed = pos if mid is None else torch.cat((pos[None], mid), dim=0)
            self._pos_cache[grid_hw] = (key, packed.detach())
        return pos, mid

    def _split_cached(self, packed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        if not self.spec.use_mid_position_embeddings:
            return packed, None
        return packed[0], packed[1:]

    def precompute_position_embeddings(self, height_px: int, width_px: int) -> None:
        """Fill the cache for a fixed camera size so the first frame pays nothing."""
        p = self.spec.patch_size
        with torch.no_grad():
            self.position_embeddings_for((height_px // p, width_px // p))

    def forward(self, pixel_values: torch.Tensor) -> YolosOutput:
        """pixel_values [B, C, H, W], normalised (see normalise_pixels)."""
        spec = self.spec
        if pixel_values.ndim != 4 or pixel_values.shape[1] != spec.num_channels:
            raise ValueError(
                f"pixel_values must be [B, {spec.num_channels}, H, W], got "
                f"{list(pixel_values.shape)}"
            )
        b, _, h_px, w_px = pixel_values.shape
        if h_px < spec.patch_size or w_px < spec.patch_size:
            raise ValueError(f"input {h_px}x{w_px} px is smaller than one {spec.patch_size} patch")
        emb = self.vit.embeddings
        patches, fine = emb.embed(pixel_values)  # [B, d, h, w], [B, 4W, 2h, 2w] | None
        gh, gw = patches.shape[-2:]
        tokens = patches.flatten(2).transpose(1, 2)  # [B, h*w, d]
        cls_tok = emb.cls_token.expand(b, -1, -1)
        det_tok = emb.detection_tokens.expand(b, -1, -1)
        x = torch.cat((cls_tok, tokens, det_tok), dim=1)  # [B, 1 + h*w + D, d]
        pos, mid = self.position_embeddings_for((gh, gw))
        x = F.dropout(x + pos, spec.dropout, self.training)
        for i, layer in enumerate(self.vit.encoder.layer):
            x = layer(x)
            if mid is not None and i < spec.num_layers - 1:
                x = x + mid[i]
        x = self.vit.layernorm(x)
        n_patch = gh * gw
        patch_grid = x[:, 1 : 1 + n_patch].reshape(b, gh, gw, spec.hidden_size)
        det = x[:, 1 + n_patch :]  # [B, D, d]
        if spec.num_detection_tokens > 0:
            logits = self.class_labels_classifier(det)
            boxes = self.bbox_predictor(det).sigmoid()
        else:
            logits = det.new_zeros(b, 0, spec.num_labels + 1)
            boxes = det.new_zeros(b, 0, 4)
        return YolosOutput(
            logits=logits,
            pred_boxes=boxes,
            det_tokens=det,
            patch_tokens=patch_grid,
            person_class_index=spec.person_class_index,
            input_size_hw=(int(h_px), int(w_px)),
            patch_size=spec.patch_size,
            fine_features=fine,
        )


def _activation(name: str) -> nn.Module:
    # Hugging Face: "gelu" is the exact erf form; "gelu_new" and "gelu_pytorch_tanh" the
    # tanh approximation.
    if name == "gelu":
        return nn.GELU()
    if name in ("gelu_new", "gelu_pytorch_tanh"):
        return nn.GELU(approximate="tanh")
    if name == "relu":
        return nn.ReLU()
    raise ValueError(f"unsupported activation {name!r}")


def _trunc_normal(t: torch.Tensor, generator: torch.Generator | None, std: float = 0.02) -> None:
    # Truncated at two standard deviations, as timm/DeiT do.
    nn.init.trunc_normal_(t, std=std, a=-2 * std, b=2 * std, generator=generator)
