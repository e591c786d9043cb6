"""The ONNX side of the per-frame network: the graphs, their export, ONNX Runtime sessions.

Two graphs (written by :func:`export_onnx`, into a model folder by :func:`export_model_dir`):

- ``frame.onnx``: RGB pixels in [0, 1] [1, 3, H, W] at the model's fixed input size ->
  normalisation, the YOLOS backbone with its position embeddings precomputed for that
  size (a constant: no bicubic interpolation per frame), the dense person head. Outputs
  ``patch_tokens`` [1, h, w, d], and ``heat_prob`` [1, 1, 2h, 2w] + ``ltrb_cells``
  [1, 4, 2h, 2w] (dense path) and/or ``det_logits`` [1, D, C+1], ``det_boxes`` [1, D, 4],
  ``det_tokens`` [1, D, d] (detection-token path). Peak decoding, person vectors and the
  ReID head stay in torch: they are small, and their output sizes vary per frame.
- ``action.onnx``: ``vectors`` [1, w, d_person] + ``valid`` [1, w] bool -> ``logits``
  [1, 3] and ``attention`` [1, w].

:class:`OnnxFrameNet` and :class:`OnnxActionHead` run them and hand back the same
objects the torch path produces, so the pipeline does not care which backend ran.
"""

from __future__ import annotations

import copy
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from escort_robot.perception.action_head import ActionHead, ActionHeadOutput, ActionHeadSpec
from escort_robot.perception.dense_head import DensePersonHead
from escort_robot.perception.export import ONNX_FILES, ModelParts, read_model_dir, write_model_dir
from escort_robot.perception.yolos import YolosBackbone, YolosOutput, normalise_pixels

FRAME_INPUT = "pixels_rgb01"
DENSE_OUTPUTS = ("heat_prob", "ltrb_cells")
TOKEN_OUTPUTS = ("det_logits", "det_boxes", "det_tokens")
ACTION_INPUTS = ("vectors", "valid")
ACTION_OUTPUTS = ("logits", "attention")
ONNX_OPSET = 17
# Dynamic int8 for the matrix products only. ONNX Runtime's ConvInteger has no fast CPU
# kernel: on an AVX2 EPYC (1 thread) the four int8 convolutions of the shipped frame
# graph (patch projection, dense-head neck / heat / box) took 19.6 of its 45.9 ms, against
# 4.6 ms for the same convolutions in fp32; the whole graph went from ~42 to ~28 ms.
INT8_OP_TYPES = ("MatMul",)
# Largest |ORT fp32 - torch fp32| accepted per output, on the same input (measured at
# 192x320 with random weights: tokens 6e-6, heat 1e-7, ltrb 3e-7, action logits 2e-8).
PARITY_ATOL = {
    "heat_prob": 1e-4,
    "ltrb_cells": 1e-3,
    "patch_tokens": 1e-3,
    "det_logits": 1e-3,
    "det_boxes": 1e-4,
    "det_tokens": 1e-3,
    "logits": 1e-4,
}


class FrameGraph(nn.Module):
    """The per-frame network as one graph at a fixed input size (see the module docstring).

    Re-states YolosBackbone.forward with the position embeddings as constants; the
    export parity test holds the two equal.
    """

    pos: torch.Tensor  # [1, S, d] initial position embeddings for this input size
    mid: torch.Tensor | None  # [L-1, 1, S, d] mid-layer ones (YOLOS-S/B), or None

    def __init__(
        self,
        backbone: YolosBackbone,
        dense_head: DensePersonHead | None,
        input_size_hw: tuple[int, int],
    ) -> None:
        super().__init__()
        self.backbone = backbone
        self.dense_head = dense_head
        self.input_size_hw = input_size_hw
        p = backbone.spec.patch_size
        self.grid_hw = (input_size_hw[0] // p, input_size_hw[1] // p)
        with torch.no_grad():
            pos, mid = backbone.position_embeddings_for(self.grid_hw)
        self.register_buffer("pos", pos.detach().clone())  # [1, S, d]
        self.register_buffer("mid", None if mid is None else mid.detach().clone())  # [L-1, 1, S, d]

    def output_names(self) -> list[str]:
        names = ["patch_tokens"]
        if self.dense_head is not None:
            names += DENSE_OUTPUTS
        if self.backbone.spec.num_detection_tokens > 0:
            names += TOKEN_OUTPUTS
        return names

    def forward(self, pixels_rgb01: torch.Tensor) -> tuple[torch.Tensor, ...]:
        bb, spec = self.backbone, self.backbone.spec
        emb = bb.vit.embeddings
        patches, fine = emb.embed(normalise_pixels(pixels_rgb01))  # [1, d, h, w]
        tokens = patches.flatten(2).transpose(1, 2)  # [1, h*w, d]
        b = pixels_rgb01.shape[0]
        pieces = [emb.cls_token.expand(b, -1, -1), tokens]
        if spec.num_detection_tokens > 0:
            # Only when there are any: the exporter mis-sizes a concatenated empty tensor.
            pieces.append(emb.detection_tokens.expand(b, -1, -1))
        x = torch.cat(pieces, 1)  # [1, 1 + h*w + D, d]
        x = x + self.pos
        for i, layer in enumerate(bb.vit.encoder.layer):
            x = layer(x)
            if self.mid is not None and i < spec.num_layers - 1:
                x = x + self.mid[i]
        x = bb.vit.layernorm(x)
        gh, gw = self.grid_hw
        n_patch = gh * gw
        grid = x[:, 1 : 1 + n_patch].reshape(b, gh, gw, spec.hidden_size)  # [1, h, w, d]
        outputs: list[torch.Tensor] = [grid]
        if self.dense_head is not None:
            dense = self.dense_head(grid, fine)
            outputs += [dense.heat_logits.sigmoid(), dense.ltrb_cells]
        if spec.num_detection_tokens > 0:
            det = x[:, 1 + n_patch :]  # [1, D, d]
            outputs += [bb.class_labels_classifier(det), bb.bbox_predictor(det).sigmoid(), det]
        return tuple(outputs)


class ActionGraph(nn.Module):
    def __init__(self, head: ActionHead) -> None:
        super().__init__()
        self.head = head

    def forward(self, vectors: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.head(vectors, valid)
        return out.logits, out.attention


def session_options(threads: int | None) -> Any:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads) if threads else 0  # 0: ORT's default
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return options


def open_session(path: Path | str, threads: int | None) -> Any:
    """An ONNX Runtime CPU session, or a ValueError naming the file."""
    import onnxruntime as ort

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: ONNX file not found (run `escort-robot export` first)")
    try:
        return ort.InferenceSession(
            str(p), session_options(threads), providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # ORT raises its own exception types for bad files
        raise ValueError(f"{p}: not a loadable ONNX model ({exc})") from exc


class OnnxFrameNet:
    """Runs frame.onnx; returns (YolosOutput, heat_prob | None, ltrb_cells | None)."""

    def __init__(
        self,
        path: Path | str,
        backbone_spec_patch: int,
        person_class_index: int,
        input_size_hw: tuple[int, int],
        threads: int | None = None,
    ) -> None:
        self.session = open_session(path, threads)
        self.patch_size = backbone_spec_patch
        self.person_class_index = person_class_index
        self.input_size_hw = input_size_hw
        self.names = [o.name for o in self.session.get_outputs()]
        shape = self.session.get_inputs()[0].shape
        if [int(s) for s in shape[2:]] != list(input_size_hw):
            raise ValueError(
                f"{path}: exported for input {shape[2:]}, but the model folder says "
                f"{list(input_size_hw)}"
            )

    def __call__(
        self, pixels_rgb01: torch.Tensor
    ) -> tuple[YolosOutput, torch.Tensor | None, torch.Tensor | None]:
        arrays = self.session.run(None, {FRAME_INPUT: pixels_rgb01.numpy()})
        got = {n: torch.from_numpy(np.asarray(a)) for n, a in zip(self.names, arrays, strict=True)}
        tokens = got["patch_tokens"]
        d = tokens.shape[-1]
        empty = tokens.new_zeros(1, 0, d)
        out = YolosOutput(
            logits=got.get("det_logits", tokens.new_zeros(1, 0, 2)),
            pred_boxes=got.get("det_boxes", tokens.new_zeros(1, 0, 4)),
            det_tokens=got.get("det_tokens", empty),
            patch_tokens=tokens,
            person_class_index=self.person_class_index,
            input_size_hw=self.input_size_hw,
            patch_size=self.patch_size,
        )
        return out, got.get("heat_prob"), got.get("ltrb_cells")


class OnnxActionHead(nn.Module):
    """action.onnx behind ActionHead's interface, so ActionStream runs it unchanged."""

    def __init__(self, path: Path | str, spec: ActionHeadSpec, threads: int | None = None) -> None:
        super().__init__()
        self.spec = spec
        self.session = open_session(path, threads)
        # ActionStream reads dtype and device from the first parameter.
        self._dtype_anchor = nn.Parameter(torch.zeros(0), requires_grad=False)

    def forward(self, vectors: torch.Tensor, valid: torch.Tensor) -> ActionHeadOutput:
        w = self.spec.window
        if vectors.shape[0] != 1 or vectors.shape[1] != w:
            # The graph is exported for one full window: pad shorter ones as masked.
            vectors, valid = _pad_window(vectors, valid, w)
        logits, attention = self.session.run(
            None,
            {
                ACTION_INPUTS[0]: vectors.float().numpy(),
                ACTION_INPUTS[1]: valid.bool().numpy(),
            },
        )
        return ActionHeadOutput(torch.from_numpy(logits), torch.from_numpy(attention))


def _pad_window(
    vectors: torch.Tensor, valid: torch.Tensor, window: int
) -> tuple[torch.Tensor, torch.Tensor]:
    if vectors.shape[0] != 1 or vectors.shape[1] > window:
        raise ValueError(
            f"the exported action head takes one window of <= {window} frames, "
            f"got {list(vectors.shape[:2])}"
        )
    missing = window - vectors.shape[1]
    return F.pad(vectors, (0, 0, missing, 0)), F.pad(valid, (missing, 0), value=False)


# --- export -----------------------------------------------------------------------------------


def export_onnx(parts: ModelParts, out_dir: Path | str, int8: bool = False) -> dict[str, Any]:
    """Write frame.onnx and action.onnx (and their int8 versions) into ``out_dir``; check
    ORT against torch on one random input; record the files in ``parts.onnx``."""
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    h, w = parts.input_hw()
    frame_graph = FrameGraph(parts.backbone, parts.dense_head, (h, w)).eval()
    pixels = torch.rand(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    report: dict[str, Any] = {"opset": ONNX_OPSET, "input_size_hw": [h, w]}
    t0 = time.perf_counter()
    _export(
        frame_graph,
        (pixels,),
        root / ONNX_FILES["frame"],
        [FRAME_INPUT],
        frame_graph.output_names(),
    )
    spec = parts.action_head.spec
    vectors = torch.randn(
        1, spec.window, spec.input_size, generator=torch.Generator().manual_seed(1)
    )
    valid = torch.ones(1, spec.window, dtype=torch.bool)
    valid[0, : spec.window // 3] = False
    action_graph = ActionGraph(parts.action_head).eval()
    _export(
        action_graph,
        (vectors, valid),
        root / ONNX_FILES["action"],
        list(ACTION_INPUTS),
        list(ACTION_OUTPUTS),
    )
    report["export_s"] = time.perf_counter() - t0
    parts.onnx["frame"] = root / ONNX_FILES["frame"]
    parts.onnx["action"] = root / ONNX_FILES["action"]
    report["parity_fp32"] = onnx_parity(
        parts, frame_graph, action_graph, pixels, vectors, valid, ""
    )
    if int8:
        from onnxruntime.quantization import QuantType, quantize_dynamic

        for name in ("frame", "action"):
            quantize_dynamic(
                str(parts.onnx[name]),
                str(root / ONNX_FILES[f"{name}_int8"]),
                weight_type=QuantType.QInt8,
                op_types_to_quantize=list(INT8_OP_TYPES),
            )
            parts.onnx[f"{name}_int8"] = root / ONNX_FILES[f"{name}_int8"]
        report["delta_int8"] = onnx_parity(
            parts, frame_graph, action_graph, pixels, vectors, valid, "_int8"
        )
    report["files"] = {k: str(v) for k, v in parts.onnx.items()}
    return report


def export_model_dir(
    model_dir: Path | str | None,
    out_dir: Path | str,
    int8: bool = True,
    parts: ModelParts | None = None,
    nms_iou: float | None = None,
    person_score: float | None = None,
) -> dict[str, Any]:
    """A model folder with ONNX files: the parts are saved (copied) into ``out_dir``
    beside frame.onnx / action.onnx, so ``out_dir`` loads with any backend. ``nms_iou``
    and ``person_score`` (when given) set the dense head's decoding in the copy
    (DenseHeadSpec); no weight changes. It lives here, above the model-folder format of
    :mod:`escort_robot.perception.export`, which it writes through."""
    if parts is None:
        if model_dir is None:
            raise ValueError("export_model_dir: give a model folder or parts")
        parts = read_model_dir(model_dir)
    if nms_iou is not None or person_score is not None:
        if parts.dense_head is None:
            raise ValueError("nms_iou / person_score: the model has no dense person head")
        head = copy.copy(parts.dense_head)  # the same weights; the caller's spec untouched
        head.spec = replace(
            head.spec,
            nms_iou=head.spec.nms_iou if nms_iou is None else nms_iou,
            person_score=head.spec.person_score if person_score is None else person_score,
        )
        parts = replace(parts, dense_head=head)
    root = Path(out_dir)
    report = export_onnx(parts, root, int8=int8)
    write_model_dir(root, parts)
    report["model_dir"] = str(root)
    return report


def _export(
    module: torch.nn.Module,
    args: tuple[torch.Tensor, ...],
    path: Path,
    inputs: list[str],
    outputs: list[str],
) -> None:
    import warnings

    # Without grad, eval-mode TransformerEncoderLayer takes its fused "fast path"
    # (aten::_transformer_encoder_layer_fwd), which has no ONNX symbolic: trace the plain
    # path instead.
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with warnings.catch_warnings(), torch.no_grad():
            warnings.simplefilter("ignore")  # tracer warnings about shape checks in Python
            torch.onnx.export(
                module,
                args,
                str(path),
                dynamo=False,
                opset_version=ONNX_OPSET,
                input_names=inputs,
                output_names=outputs,
            )
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)
        module.eval()  # export restores the module's previous mode; keep it in eval


def onnx_parity(
    parts: ModelParts,
    frame_graph: torch.nn.Module,
    action_graph: torch.nn.Module,
    pixels: torch.Tensor,
    vectors: torch.Tensor,
    valid: torch.Tensor,
    suffix: str,
) -> dict[str, float]:
    """Largest absolute difference of every ORT output from torch's on the same input."""
    result: dict[str, float] = {}
    with torch.no_grad():
        ref_frame = [t.numpy() for t in frame_graph(pixels)]
        ref_action = [t.numpy() for t in action_graph(vectors, valid)]
    session = open_session(parts.onnx[f"frame{suffix}"], threads=None)
    names = [o.name for o in session.get_outputs()]
    for name, got, ref in zip(
        names,
        session.run(None, {session.get_inputs()[0].name: pixels.numpy()}),
        ref_frame,
        strict=True,
    ):
        result[name] = float(np.abs(np.asarray(got) - ref).max())
    session = open_session(parts.onnx[f"action{suffix}"], threads=None)
    got_action = session.run(None, {"vectors": vectors.numpy(), "valid": valid.numpy()})
    result["logits"] = float(np.abs(got_action[0] - ref_action[0]).max())
    return result
