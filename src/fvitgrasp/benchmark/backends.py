"""Ways of running a grasp model ("backends") for the speed benchmark.

Each backend turns ``(model, dtype, device, example batch)`` into a plain callable
``x -> outputs`` (a float tensor on the model's device), or raises
:class:`BackendUnavailable` with the reason when that combination cannot run here.

=================  ======================================================================
``eager``          the faithful model as built; reduced precision through
                   ``torch.autocast`` (the usual way to run a PyTorch model in bf16/fp16).
``fast``           :func:`fvitgrasp.models.fast.optimize_for_inference`: deformable conv
                   as gather + matmul, BatchNorm folded, weights cast once, channels-last.
``compile``        ``torch.compile`` (Inductor) of ``fast``, with weight freezing
                   (constant-folded, oneDNN-prepacked weights on CPU).
``autotune``       as ``compile`` with ``mode="max-autotune-no-cudagraphs"``: Inductor
                   also tries its own GEMM templates (on CPU: C++ micro-kernels using
                   AMX / AVX-512 with fused epilogues) and keeps the fastest per matmul.
                   Slow to compile (minutes on 2 cores).
``cudagraphs``     CUDA only: ``torch.compile(mode="reduce-overhead")`` of ``fast`` --
                   Inductor kernels replayed as one CUDA graph per shape.
``onnxruntime``    ``fast`` (float32) exported to ONNX (opset 17; ``GridSample`` for the
                   deformable sampling) and run by ONNX Runtime (CPU, or the CUDA
                   execution provider when present). float32 only.
=================  ======================================================================
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import torch
from torch import nn

from fvitgrasp.models.fast import compile_for_inference, optimize_for_inference

__all__ = ["BACKENDS", "DTYPES", "BackendUnavailable", "Prepared", "prepare_backend"]

BACKENDS = ("eager", "fast", "compile", "autotune", "cudagraphs", "onnxruntime")
DTYPES: dict[str, torch.dtype] = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


class BackendUnavailable(RuntimeError):
    """This backend / dtype / device combination cannot run here (message says why)."""


@dataclass
class Prepared:
    """A ready-to-time callable and how long preparing it took (export, compile on first call)."""

    fn: Callable[[torch.Tensor], torch.Tensor]
    setup_s: float
    note: str = ""


def _check_supported(backend: str, dtype_name: str, device: torch.device) -> None:
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    if dtype_name not in DTYPES:
        raise ValueError(f"unknown dtype {dtype_name!r}; expected one of {', '.join(DTYPES)}")
    if backend == "cudagraphs" and device.type != "cuda":
        raise BackendUnavailable("CUDA graphs need a CUDA device")
    if dtype_name == "fp16" and device.type != "cuda":
        raise BackendUnavailable("fp16 is benchmarked on CUDA only (no fast fp16 CPU kernels in PyTorch)")
    if backend == "onnxruntime" and dtype_name != "fp32":
        raise BackendUnavailable("the ONNX Runtime path is float32 only")


def prepare_backend(
    model: nn.Module,
    backend: str,
    dtype_name: str,
    device: torch.device,
    example: torch.Tensor,
    threads: int | None = None,
) -> Prepared:
    """Build the callable for ``backend`` x ``dtype_name`` and run it once on ``example``.

    ``model`` is the faithful eval-mode model on ``device``; it is not modified. The first
    call (where compilation happens) is part of ``setup_s``.
    """
    _check_supported(backend, dtype_name, device)
    dtype = DTYPES[dtype_name]
    t0 = time.perf_counter()
    note = ""
    if backend == "eager":
        if dtype == torch.float32:
            fn = model
        else:
            def fn(x, _m=model, _dt=dtype, _dev=device.type):
                with torch.autocast(device_type=_dev, dtype=_dt):
                    return _m(x)
    elif backend == "fast":
        fn = optimize_for_inference(model, dtype=dtype)
    elif backend in ("compile", "autotune", "cudagraphs"):
        mode = {"compile": None, "autotune": "max-autotune-no-cudagraphs", "cudagraphs": "reduce-overhead"}[backend]
        fn = _compiled(model, dtype, device, example, mode)
    else:
        fn, note = _onnxruntime(model, device, example, threads)
    with torch.no_grad():
        out = fn(example)
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    if not isinstance(out, torch.Tensor):
        raise BackendUnavailable(f"backend {backend} returned {type(out).__name__}, not a tensor")
    return Prepared(fn=fn, setup_s=time.perf_counter() - t0, note=note)


def _compiled(model: nn.Module, dtype: torch.dtype, device: torch.device, example: torch.Tensor, mode: str | None):
    try:
        return compile_for_inference(model, example, dtype=dtype, mode=mode)
    except RuntimeError as exc:
        raise BackendUnavailable(str(exc)) from exc


def _onnxruntime(model: nn.Module, device: torch.device, example: torch.Tensor, threads: int | None):
    from fvitgrasp.models.fast import onnxruntime_for_inference

    try:
        fn = onnxruntime_for_inference(model, example, threads, cuda=device.type == "cuda")
    except RuntimeError as exc:
        raise BackendUnavailable(str(exc)) from exc
    return fn, f"onnx {fn.size_mb:.0f} MB, {fn.provider}"
