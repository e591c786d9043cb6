"""Which inference engine and precision suit this CPU ("auto" in the configuration).

bf16 autocast is only fast where the CPU multiplies bf16 natively (AVX512-BF16 or AMX
on x86). Elsewhere PyTorch emulates it: on an AVX2-only AMD EPYC the shipped backbone
took 282 ms a frame in bf16 against 39 ms in fp32 (one thread), and the int8 ONNX
graph ran the whole frame in 37 ms against 61 ms for torch fp32. Native bf16 is not
enough for torch to win the robot's frame, though: on an AMD EPYC with AVX512-BF16 and
no AMX the shipped model's frame took 29.2 ms in torch bf16 against 11.6 ms in the int8
graphs (`bench perception --threads 1`), and end to end on real 1280x720 footage the
p99 capture-to-command latency was 78-104 ms against 49 ms (docs/benchmarks.md, "Real
frames end to end"). Only AMX's matrix tiles made torch bf16 the faster (an Intel Xeon,
2026-12-18). So "auto" picks

    precision: bf16 with native bf16, else fp32 (training, and the torch backend);
    backend:   torch with AMX, else the model folder's int8 ONNX graphs when it has
               them (onnx-int8), else torch.
"""

from __future__ import annotations

import logging
from collections.abc import Collection

import torch

log = logging.getLogger("escort_robot.perception")

BACKENDS = ("auto", "torch", "onnx", "onnx-int8")
PRECISIONS = ("auto", "fp32", "bf16")
INT8_GRAPHS = ("frame_int8", "action_int8")


def cpu_has_native_bf16() -> bool:
    """Whether this CPU runs bf16 matrix products in hardware (AVX512-BF16 or AMX)."""
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in checks)


def cpu_has_amx() -> bool:
    """Whether this CPU has AMX matrix tiles (where torch bf16 beats the int8 graphs)."""
    return bool(getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)())


def resolve_precision(requested: str, native_bf16: bool | None = None) -> str:
    """'auto' -> bf16 with native bf16, else fp32; 'fp32' / 'bf16' as given."""
    if requested not in PRECISIONS:
        raise ValueError(f"precision {requested!r}: choose one of {', '.join(PRECISIONS)}")
    native = cpu_has_native_bf16() if native_bf16 is None else native_bf16
    if requested == "auto":
        return "bf16" if native else "fp32"
    if requested == "bf16" and not native:
        log.warning(
            "perception precision bf16 on a CPU without native bf16 (no AVX512-BF16 or AMX): "
            "PyTorch emulates it, several times slower than fp32; 'auto' chooses for the CPU"
        )
    return requested


def resolve_backend(requested: str, onnx_graphs: Collection[str], amx: bool | None = None) -> str:
    """'auto' -> torch with AMX, else onnx-int8 when the model has it, else torch."""
    if requested not in BACKENDS:
        raise ValueError(f"backend {requested!r}: choose one of {', '.join(BACKENDS)}")
    if requested != "auto":
        return requested
    tiles = cpu_has_amx() if amx is None else amx
    if not tiles and all(name in onnx_graphs for name in INT8_GRAPHS):
        return "onnx-int8"
    return "torch"
