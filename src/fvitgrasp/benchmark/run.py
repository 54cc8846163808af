"""The speed benchmark: models x backends x dtypes x batch sizes, side by side in one process.

Method. For each batch size, every (model, backend, dtype) combination is prepared
first (export / compile / first call, timed as ``setup_s``), then all of them are timed
**interleaved**: each round calls every runner once, in an order rotated from round to
round, so a load change on a shared machine hits all combinations alike and the
ratios between them stay meaningful. Per-call wall time (with CUDA synchronisation)
gives ``latency_ms_median`` / ``latency_ms_p90``; ``fps = batch / median``.

Correctness. Every row also carries ``max_abs_diff``: the largest absolute difference
between its outputs and the faithful eager float32 model's on the same batch.
float32 paths must stay within ``FP32_TOLERANCE`` (``within_tolerance``); reduced
precision paths report their deviation, and ``metric_agreement``: the share of images
whose reduced-precision grasp counts as correct against the float32 grasp under the
rectangle metric (IoU > 0.25, angle < 30 deg) -- meaningful with trained weights
(``checkpoint``), reported for random weights too.

Rows (the JSON is a list of them)::

    {model, backend, device, dtype, batch, params_m, gflops, latency_ms_median,
     latency_ms_p90, fps, max_abs_diff, within_tolerance, metric_agreement, setup_s,
     img_size, threads, iters, note}

``gflops`` is GMACs at batch 1 (the paper's convention, see :mod:`.flops`).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
import torch._dynamo

from fvitgrasp.atomic import write_bytes_atomic
from fvitgrasp.benchmark.backends import BACKENDS, DTYPES, BackendUnavailable, prepare_backend
from fvitgrasp.benchmark.flops import count_gmacs, count_params

__all__ = ["BenchmarkSpec", "run_benchmark", "format_table", "format_markdown", "write_rows", "FP32_TOLERANCE", "ROW_KEYS"]

FP32_TOLERANCE = 1e-4
ROW_KEYS = (
    "model", "backend", "device", "dtype", "batch", "params_m", "gflops",
    "latency_ms_median", "latency_ms_p90", "fps",
)
BASELINE_MODEL = "resnet50"


@dataclass
class BenchmarkSpec:
    """What to measure. Defaults are the issue's comparison on this machine's CPU."""

    models: Sequence[str] = ("fvit_grasp_s", "resnet50")
    backends: Sequence[str] = ("eager", "fast", "compile", "autotune", "onnxruntime")
    dtypes: Sequence[str] = ("fp32", "bf16")
    batch_sizes: Sequence[int] = (1, 8)
    device: str = "cpu"
    img_size: tuple[int, int] = (224, 224)
    warmup: int = 5
    iters: int = 30
    threads: int | None = None
    checkpoint: str | None = None  # trained GraspModel checkpoint replacing the first LITv2 model's random weights
    seed: int = 0
    skipped: list[str] = field(default_factory=list)  # filled by run_benchmark: "combo: reason"

    def validate(self) -> None:
        if not self.models:
            raise ValueError("benchmark: no models given")
        bad = [b for b in self.backends if b not in BACKENDS]
        if bad:
            raise ValueError(f"benchmark: unknown backend(s) {bad}; choose from {', '.join(BACKENDS)}")
        bad = [d for d in self.dtypes if d not in DTYPES]
        if bad:
            raise ValueError(f"benchmark: unknown dtype(s) {bad}; choose from {', '.join(DTYPES)}")
        if not self.batch_sizes or min(self.batch_sizes) < 1:
            raise ValueError(f"benchmark: batch sizes must be >= 1, got {list(self.batch_sizes)}")
        if self.iters < 1 or self.warmup < 0:
            raise ValueError(f"benchmark: need iters >= 1 and warmup >= 0, got {self.iters}, {self.warmup}")
        h, w = self.img_size
        if h % 32 or w % 32 or h <= 0 or w <= 0:
            raise ValueError(f"benchmark: img_size must be positive multiples of 32, got {h}x{w}")
        if self.device.startswith("cuda") and not torch.cuda.is_available():
            raise ValueError(f"benchmark: device {self.device!r} requested but CUDA is not available here")


def _build_models(spec: BenchmarkSpec, device: torch.device) -> dict[str, torch.nn.Module]:
    from fvitgrasp.models.checkpoint_io import load_checkpoint
    from fvitgrasp.models.registry import create_model, list_models

    models = {}
    for name in spec.models:
        if name not in list_models():
            raise ValueError(f"benchmark: unknown model {name!r}; registered: {', '.join(list_models())}")
        torch.manual_seed(spec.seed)
        # at the benchmarked input size: a spatial head is built for one input size
        models[name] = create_model(name, img_size=tuple(spec.img_size))
    if spec.checkpoint:
        model, _ = load_checkpoint(spec.checkpoint)
        models[f"{model.config.name}@ckpt"] = model
    for m in models.values():
        m.eval().requires_grad_(False).to(device)
    return models


def _metric_agreement(model: torch.nn.Module, ref: torch.Tensor, out: torch.Tensor, img_size: tuple[int, int]) -> float | None:
    """Share of images whose ``out`` grasp is correct against the ``ref`` grasp (rectangle metric)."""
    try:
        from fvitgrasp.geometry.metric import grasp_success
        from fvitgrasp.models.encoding import decode_outputs
    except ImportError:
        return None
    head_type = getattr(getattr(model, "config", None), "head_type", None)
    if head_type is None:
        return None
    size = (img_size[1], img_size[0])  # (W, H)
    ref_r = decode_outputs(ref.float().cpu(), head_type, size)
    out_r = decode_outputs(out.float().cpu(), head_type, size)
    ok = [bool(grasp_success(out_r[i : i + 1], ref_r[i : i + 1])[0]) for i in range(len(ref_r))]
    return float(np.mean(ok)) if ok else None


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time_interleaved(
    runners: dict[tuple, Callable], x: torch.Tensor, warmup: int, iters: int, device: torch.device, progress
) -> dict[tuple, list[float]]:
    keys = list(runners)
    times: dict[tuple, list[float]] = {k: [] for k in keys}
    with torch.no_grad():
        for _ in range(warmup):
            for k in keys:
                runners[k](x)
        _sync(device)
        for r in range(iters):
            order = keys[r % len(keys) :] + keys[: r % len(keys)]
            for k in order:
                t0 = time.perf_counter()
                runners[k](x)
                _sync(device)
                times[k].append(time.perf_counter() - t0)
            if progress is not None:
                progress.update(1)
    return times


def run_benchmark(spec: BenchmarkSpec, show_progress: bool = True) -> list[dict[str, Any]]:
    """Measure every combination of ``spec``; returns the rows (see the module docstring)."""
    from tqdm import tqdm

    spec.validate()
    if spec.threads:
        torch.set_num_threads(spec.threads)
    threads = torch.get_num_threads()
    device = torch.device(spec.device)
    models = _build_models(spec, device)
    h, w = spec.img_size
    stats = {}
    for name, m in models.items():
        stats[name] = (count_params(m) / 1e6, count_gmacs(m, (h, w)))
    rows: list[dict[str, Any]] = []
    gen = torch.Generator().manual_seed(spec.seed)
    for batch in spec.batch_sizes:
        x = torch.randn(batch, 3, h, w, generator=gen).to(device)
        if {"compile", "autotune", "cudagraphs"} & set(spec.backends):
            torch._dynamo.reset()  # drop the previous batch size's compiled graphs
        runners: dict[tuple, Callable] = {}
        info: dict[tuple, dict[str, Any]] = {}
        combos = [(n, b, d) for n in models for b in spec.backends for d in spec.dtypes]
        bar = tqdm(combos, desc=f"prepare batch {batch}", disable=not show_progress, leave=False)
        for name, backend, dtype in bar:
            bar.set_postfix_str(f"{name} {backend} {dtype}")
            model = models[name]
            with torch.no_grad():
                ref = model(x)
            try:
                prepared = prepare_backend(model, backend, dtype, device, x, threads)
            except BackendUnavailable as exc:
                msg = f"{name} {backend} {dtype} batch {batch}: {exc}"
                if msg not in spec.skipped:
                    spec.skipped.append(msg)
                continue
            with torch.no_grad():
                out = prepared.fn(x)
            diff = float((out.float() - ref.float()).abs().max())
            fp32 = dtype == "fp32"
            info[(name, backend, dtype)] = {
                "max_abs_diff": diff,
                "within_tolerance": (diff <= FP32_TOLERANCE) if fp32 else None,
                "metric_agreement": None if fp32 else _metric_agreement(model, ref, out, (h, w)),
                "setup_s": round(prepared.setup_s, 3),
                "note": prepared.note,
            }
            runners[(name, backend, dtype)] = prepared.fn
        progress = tqdm(total=spec.iters, desc=f"time batch {batch}", disable=not show_progress, leave=False)
        times = _time_interleaved(runners, x, spec.warmup, spec.iters, device, progress)
        progress.close()
        for key, ts in times.items():
            name, backend, dtype = key
            med = statistics.median(ts)
            p90 = float(np.percentile(ts, 90))
            params_m, gflops = stats[name]
            rows.append(
                {
                    "model": name, "backend": backend, "device": str(device), "dtype": dtype, "batch": batch,
                    "params_m": round(params_m, 3), "gflops": round(gflops, 3),
                    "latency_ms_median": round(med * 1e3, 3), "latency_ms_p90": round(p90 * 1e3, 3),
                    "fps": round(batch / med, 2),
                    **info[key],
                    "img_size": [h, w], "threads": threads, "iters": spec.iters,
                }
            )
        del runners
    return rows


def _fastest(rows: list[dict], model: str, batch: int) -> dict | None:
    cands = [r for r in rows if r["model"] == model and r["batch"] == batch]
    return min(cands, key=lambda r: r["latency_ms_median"]) if cands else None


def format_table(rows: list[dict[str, Any]], baseline: str = BASELINE_MODEL) -> str:
    """A Table-II-like text table plus the headline ratios against ``baseline``.

    ``x base`` = baseline's eager fp32 median latency at the same batch / this row's
    (> 1: faster than the plain PyTorch ResNet-50); ``x same`` = against the baseline on
    the same backend and dtype.
    """
    lines = []
    head = f"{'method':<16}{'backend':<12}{'dtype':<6}{'batch':>5}{'params M':>9}{'GFLOPs':>8}{'ms med':>9}{'ms p90':>9}{'FPS':>9}{'x base':>8}{'x same':>8}  {'max|diff|':>9}{'agree':>6}"
    lines.append(head)
    lines.append("-" * len(head))
    index = {(r["model"], r["backend"], r["dtype"], r["batch"]): r for r in rows}
    for r in sorted(rows, key=lambda r: (r["batch"], r["model"] != baseline, r["model"], BACKENDS.index(r["backend"]) if r["backend"] in BACKENDS else 99, r["dtype"])):
        base = index.get((baseline, "eager", "fp32", r["batch"]))
        same = index.get((baseline, r["backend"], r["dtype"], r["batch"]))
        xb = f"{base['latency_ms_median'] / r['latency_ms_median']:.2f}" if base else "-"
        xs = f"{same['latency_ms_median'] / r['latency_ms_median']:.2f}" if same else "-"
        flag = "" if r.get("within_tolerance") in (True, None) else " FAIL"
        agree = "-" if r.get("metric_agreement") is None else f"{r['metric_agreement']:.2f}"
        lines.append(
            f"{r['model']:<16}{r['backend']:<12}{r['dtype']:<6}{r['batch']:>5}{r['params_m']:>9.1f}{r['gflops']:>8.2f}"
            f"{r['latency_ms_median']:>9.1f}{r['latency_ms_p90']:>9.1f}{r['fps']:>9.1f}{xb:>8}{xs:>8}  {r['max_abs_diff']:>9.1e}{agree:>6}{flag}"
        )
    for batch in sorted({r["batch"] for r in rows}):
        base_eager = index.get((baseline, "eager", "fp32", batch))
        base_best = _fastest(rows, baseline, batch)
        for model in sorted({r["model"] for r in rows if r["batch"] == batch and r["model"] != baseline}):
            best = _fastest(rows, model, batch)
            if best and base_eager and base_best:
                lines.append(
                    f"batch {batch}: fastest {model} = {best['backend']} {best['dtype']} {best['latency_ms_median']:.1f} ms; "
                    f"vs {baseline} eager fp32 {base_eager['latency_ms_median']:.1f} ms: x{base_eager['latency_ms_median'] / best['latency_ms_median']:.2f}; "
                    f"vs fastest {baseline} ({base_best['backend']} {base_best['dtype']} {base_best['latency_ms_median']:.1f} ms): "
                    f"x{base_best['latency_ms_median'] / best['latency_ms_median']:.2f}"
                )
    return "\n".join(lines)


def environment() -> dict[str, Any]:
    """Machine facts recorded beside the rows (printed by the CLI)."""
    return {
        "torch": torch.__version__,
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "threads": torch.get_num_threads(),
        "load_avg_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }


def write_rows(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """Write the rows as a JSON list, atomically."""
    return write_bytes_atomic(path, json.dumps(rows, indent=1) + "\n")


def format_markdown(rows: list[dict[str, Any]], baseline: str = BASELINE_MODEL) -> str:
    """The rows as a Markdown table (for docs), with the ``x base`` ratio of :func:`format_table`."""
    index = {(r["model"], r["backend"], r["dtype"], r["batch"]): r for r in rows}
    out = [
        "| method | backend | dtype | batch | params (M) | GFLOPs | ms (median) | ms (p90) | FPS | x ResNet-50 eager fp32 | max abs diff vs eager fp32 |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in sorted(rows, key=lambda r: (r["batch"], r["model"] != baseline, r["model"], BACKENDS.index(r["backend"]) if r["backend"] in BACKENDS else 99, r["dtype"])):
        base = index.get((baseline, "eager", "fp32", r["batch"]))
        ratio = f"{base['latency_ms_median'] / r['latency_ms_median']:.2f}" if base else "-"
        out.append(
            f"| {r['model']} | {r['backend']} | {r['dtype']} | {r['batch']} | {r['params_m']:.1f} | {r['gflops']:.2f} | "
            f"{r['latency_ms_median']:.1f} | {r['latency_ms_p90']:.1f} | {r['fps']:.1f} | {ratio} | {r['max_abs_diff']:.1e} |"
        )
    return "\n".join(out)
