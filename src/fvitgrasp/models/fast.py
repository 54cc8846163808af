"""Inference-only fast variants of a trained grasp model, numerically tied to the original.

:func:`optimize_for_inference` returns a *copy* in eval mode with transformations that
do not change what the network computes (fp32: within ~1e-5 of the faithful model, kept
within 1e-4 by tests):

- **Deformable conv as gather + matmul** (LITv2): the 2x2 / stride-2 deformable conv of
  token merging is computed by bilinear ``grid_sample`` + one matmul
  (:func:`fvitgrasp.models.litv2.deform_conv2x2s2_gather`) instead of torchvision's
  generic im2col kernel -- exact, several times cheaper on CPU, and traceable by
  ``torch.compile`` and the ONNX exporter (torchvision's op is neither).
- **BatchNorm folded** into the preceding (deformable) conv: ``W' = W * g / sqrt(v + eps)``,
  ``b' = (b - m) * g / sqrt(v + eps) + beta``; for ResNet-50 every conv-BN pair.
- **Reduced precision** (``dtype=torch.bfloat16`` / ``float16``): weights cast once
  (no per-call autocast casts). In LITv2's token merging the offset conv, the sample
  positions and the bilinear weights stay float32 (a bf16 position would be off by up
  to a quarter pixel); the gathered values and the merging matmul use ``dtype``. With
  ``deform_impl="torchvision"`` (no bf16 CPU kernel) the whole merging stays float32.
- Optional: **depthwise 3x3 conv as shifted multiply-adds** (``dwconv_impl="shifted"``):
  lets ``torch.compile`` fuse conv + bias + GELU into one pass; exact, but measured
  slower than oneDNN's depthwise conv on the 2-core CPU, so off by default.
- **channels-last** memory format for ResNet-50 (oneDNN's preferred conv layout; LITv2
  already runs channels-last internally).

:func:`compile_for_inference` adds ``torch.compile`` (Inductor) on top, with frozen
weights: on this project's 2-core CPU the shipped ``drake-bin`` detector (``fvit_grasp_xs``
at 256 px, batch 1) ran 12-13 ms per forward instead of ~20 ms uncompiled, the same
outputs to ~3e-7, after a compilation of 15-35 s (faster with Inductor's on-disk cache
warm); see docs/models.md.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from fvitgrasp.models.litv2 import DeformableTokenMerging, DeformConv2dPack, DWConv

__all__ = ["optimize_for_inference", "compile_for_inference", "fold_dtm_batchnorm", "fold_conv_batchnorm"]


@torch.no_grad()
def fold_dtm_batchnorm(dtm: DeformableTokenMerging) -> None:
    """Fold ``dtm.norm_layer`` (eval statistics) into ``dtm.dconv``; replaces it by Identity."""
    bn = dtm.norm_layer
    if isinstance(bn, nn.Identity):
        return
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    dconv = dtm.dconv
    dconv.weight.mul_(scale.view(-1, 1, 1, 1))
    dconv.bias.copy_((dconv.bias - bn.running_mean) * scale + bn.bias)
    dtm.norm_layer = nn.Identity()


@torch.no_grad()
def fold_conv_batchnorm(module: nn.Module) -> int:
    """Fold every ``Conv2d`` immediately followed by a ``BatchNorm2d`` sibling (torchvision
    ResNet naming: ``convN``/``bnN``, ``downsample.0``/``downsample.1``). Returns the count."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    count = 0
    for parent in list(module.modules()):
        children = dict(parent.named_children())
        pairs = [(f"conv{i}", f"bn{i}") for i in range(1, 4)]
        if isinstance(parent, nn.Sequential):
            names = list(children)
            pairs += list(zip(names[:-1], names[1:]))
        for conv_name, bn_name in pairs:
            conv, bn = children.get(conv_name), children.get(bn_name)
            if isinstance(conv, nn.Conv2d) and isinstance(bn, nn.BatchNorm2d):
                setattr(parent, conv_name, fuse_conv_bn_eval(conv, bn))
                setattr(parent, bn_name, nn.Identity())
                count += 1
    return count


def optimize_for_inference(
    model: nn.Module,
    dtype: torch.dtype = torch.float32,
    deform_impl: str = "gather",
    fold_bn: bool = True,
    channels_last: bool = True,
    dwconv_impl: str = "conv",
) -> nn.Module:
    """A fast eval-mode copy of ``model`` (a GraspModel or a bare LITv2); ``model`` is untouched.

    The copy is for inference only (folded BatchNorm cannot be trained). With
    ``dtype`` other than float32, feed it inputs of that dtype (or float32 inputs: the
    patch embedding casts them).
    """
    if deform_impl not in ("gather", "torchvision"):
        raise ValueError(f"deform_impl must be 'gather' or 'torchvision', got {deform_impl!r}")
    if dwconv_impl not in ("conv", "shifted"):
        raise ValueError(f"dwconv_impl must be 'conv' or 'shifted', got {dwconv_impl!r}")
    fast = copy.deepcopy(model).eval()
    for m in fast.modules():
        if isinstance(m, DWConv):
            m.impl = dwconv_impl
    dtms = [m for m in fast.modules() if isinstance(m, DeformableTokenMerging)]
    for m in fast.modules():
        if isinstance(m, DeformConv2dPack):
            m.impl = deform_impl
    if fold_bn:
        for dtm in dtms:
            fold_dtm_batchnorm(dtm)
        if not dtms:
            fold_conv_batchnorm(fast)
    if dtype != torch.float32:
        fast.to(dtype)
        for dtm in dtms:
            if deform_impl == "gather":  # offsets + positions float32, gather/matmul in dtype
                dtm.dconv.conv_offset.float()
            else:  # torchvision's kernel: float32 throughout
                dtm.float()
    if channels_last and not dtms:
        fast.to(memory_format=torch.channels_last)
    fast.requires_grad_(False)
    return _InputCast(fast, dtype) if dtype != torch.float32 else fast


class _InputCast(nn.Module):
    """Casts float inputs to the model dtype, so callers can keep passing float32 batches."""

    def __init__(self, inner: nn.Module, dtype: torch.dtype):
        super().__init__()
        self.inner = inner
        self.dtype = dtype
        self.config = getattr(inner, "config", None)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if isinstance(x, torch.Tensor) and x.is_floating_point():
            x = x.to(self.dtype)
        return self.inner(x)


def compile_for_inference(model: nn.Module, example: torch.Tensor, dtype: torch.dtype = torch.float32,
                          mode: str | None = None) -> nn.Module:
    """``torch.compile`` of :func:`optimize_for_inference`'s copy of ``model``, compiled now
    on ``example`` (a batch of the shape it will see) with weight freezing: the weights
    become constants (folded, prepacked for oneDNN on CPU). ``mode`` is torch.compile's
    (``"max-autotune-no-cudagraphs"``, ``"reduce-overhead"``, ...).

    Compiles for ``example``'s shape; another batch shape compiles again on its first call
    (without freezing). Raises ``RuntimeError`` saying why when compilation fails (no C++
    compiler, an unsupported op); callers may fall back to the uncompiled copy.
    """
    import torch._dynamo
    import torch._inductor.config as inductor_config

    # every prepared copy is a new module instance: a new cache entry for the same code
    torch._dynamo.config.cache_size_limit = max(torch._dynamo.config.cache_size_limit, 64)
    # dwconv_impl="shifted" (fusable with bias + GELU) measured slower than the oneDNN
    # depthwise conv on the 2-core CPU (43 vs 33 ms, compile bf16, batch 1), so not used
    fast = optimize_for_inference(model, dtype=dtype)
    compiled = torch.compile(fast, mode=mode, dynamic=False, fullgraph=False)
    # Inductor compiles lazily, on the first call: run it here, under freezing
    with inductor_config.patch(freezing=True), torch.no_grad():
        try:
            compiled(example)
            if mode == "reduce-overhead":  # CUDA graphs are recorded on a later call
                compiled(example)
                compiled(example)
        except Exception as exc:  # compiler toolchain missing, unsupported op, ...
            raise RuntimeError(f"torch.compile failed: {type(exc).__name__}: "
                               f"{str(exc).splitlines()[0][:200] if str(exc) else ''}") from exc
    return compiled


class OnnxRuntimeForward:
    """A grasp model exported to ONNX and run by ONNX Runtime: called like the torch module
    (a float tensor batch in, a float32 tensor out, on the input's device), for the batch
    shape it was exported with and any other (the batch axis is dynamic).

    Made by :func:`onnxruntime_for_inference`. ``session`` is the ``InferenceSession`` (its
    options are what runs); ``size_mb`` the exported model's size."""

    def __init__(self, session, size_mb: float):
        self.session = session
        self.size_mb = size_mb
        self.provider = session.get_providers()[0]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        y = self.session.run(None, {"image": x.detach().to("cpu", torch.float32).contiguous().numpy()})[0]
        return torch.from_numpy(y).to(x.device)


def onnxruntime_for_inference(model: nn.Module, example: torch.Tensor, threads: int | None = None,
                              cuda: bool = False, int8: bool = False) -> OnnxRuntimeForward:
    """:func:`optimize_for_inference`'s float32 copy of ``model`` exported to ONNX (opset 17;
    the deformable sampling as ``GridSample``) and loaded into an ONNX Runtime session, on
    the CPU or (``cuda``) its CUDA execution provider. ``threads``: intra-op threads
    (default ONNX Runtime's, one per core).

    On an AVX2-only 2-core CPU (AMD EPYC) the shipped zoom stage ran 36 ms per image here,
    against 41 ms compiled and 56 ms for the fast torch copy; on a CPU with native bf16
    (AMX) the compiled bf16 copy is twice as fast as this (docs/models.md).
    The session's idle threads do not spin: spinning, they took the cores from torch's own
    threads in the same process (a compiled bf16 forward 27 instead of 9 ms on 2 cores).
    With ``int8`` the weights of the matrix products (``MatMul`` / ``Gemm``: the linears,
    most of the time on a CPU) are quantized to int8 and their inputs quantized per call
    (ONNX Runtime's dynamic quantization); convolutions and attention stay float32.
    Raises ``RuntimeError`` saying why when ONNX Runtime is missing, has no CUDA provider,
    or the export fails."""
    import io
    import warnings

    try:
        import onnxruntime as ort
    except ImportError as exc:
        raise RuntimeError("onnxruntime is not installed") from exc
    providers = ["CPUExecutionProvider"]
    if cuda:
        if "CUDAExecutionProvider" not in ort.get_available_providers():
            raise RuntimeError("onnxruntime has no CUDAExecutionProvider here (install onnxruntime-gpu)")
        providers = ["CUDAExecutionProvider", "CPUExecutionProvider"]
    fast = optimize_for_inference(model, dtype=torch.float32).to("cpu")
    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            torch.onnx.export(fast, (example.detach().to("cpu", torch.float32),), buf, opset_version=17,
                              dynamo=False, input_names=["image"], output_names=["grasp"],
                              dynamic_axes={"image": {0: "batch"}, "grasp": {0: "batch"}})
        except Exception as exc:
            raise RuntimeError(f"ONNX export failed: {type(exc).__name__}: "
                               f"{str(exc).splitlines()[0][:200] if str(exc) else ''}") from exc
    onnx_bytes = _quantized_int8(buf.getvalue()) if int8 else buf.getvalue()
    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if threads:
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
    session = ort.InferenceSession(onnx_bytes, options, providers=providers)
    return OnnxRuntimeForward(session, len(onnx_bytes) / 1e6)


def _quantized_int8(onnx_bytes: bytes) -> bytes:
    """``onnx_bytes`` with its ``MatMul`` / ``Gemm`` weights in int8 (dynamic quantization;
    the shape-inference pre-pass first, as ONNX Runtime recommends)."""
    import tempfile
    from pathlib import Path

    from onnxruntime.quantization import QuantType, quantize_dynamic
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory() as tmp:
        raw, pre, out = (Path(tmp) / n for n in ("model.onnx", "pre.onnx", "int8.onnx"))
        raw.write_bytes(onnx_bytes)
        try:
            quant_pre_process(str(raw), str(pre))
        except Exception as exc:
            raise RuntimeError(f"ONNX int8 pre-processing failed: {type(exc).__name__}: {exc}") from exc
        quantize_dynamic(str(pre), str(out), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Gemm"])
        return out.read_bytes()
