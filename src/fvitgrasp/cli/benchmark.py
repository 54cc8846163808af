"""``fvitgrasp benchmark``: speed of grasp models side by side (the paper's Table II)."""

from __future__ import annotations

import argparse

DESCRIPTION = """\
Measure, in one process and interleaved (so machine load hits every combination alike),
batch-1 latency (median, p90) and batch-N throughput of grasp models for every
model x backend x dtype x batch size, check each fast path against the faithful eager
float32 model (float32 paths within 1e-4 max abs diff; reduced precision reports its
deviation), print a table like the paper's Table II and write the rows as JSON.

Backends: eager (faithful model; bf16/fp16 by autocast), fast (deformable conv as
gather+matmul, BatchNorm folded, weights cast once), compile (torch.compile of fast,
frozen weights), autotune (compile with max-autotune GEMM templates; minutes to
compile), cudagraphs (CUDA only), onnxruntime (fp32). Combinations that cannot
run here (fp16 on CPU, CUDA graphs without CUDA, ...) are listed as skipped.
GFLOPs are GMACs at batch 1 (the paper's convention). Random weights unless
--checkpoint (timings do not depend on the weights; the bf16 metric check does).

Example: fvitgrasp benchmark --models fvit_grasp_s,resnet50 --device cpu --batch-sizes 1,8 --out bench.json
"""


def _csv(kind):
    def parse(text: str):
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError("expected a comma-separated list")
        return [kind(t) for t in items]

    return parse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "benchmark",
        help="latency / throughput of grasp models, backends and dtypes (Table II)",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--models", type=_csv(str), default=None,
                   help="comma-separated registered models (default: fvit_grasp_s,resnet50; --quick: fvit_grasp_tiny)")
    p.add_argument("--backends", type=_csv(str), default=None,
                   help="comma-separated backends of eager,fast,compile,autotune,cudagraphs,onnxruntime "
                        "(default: all but cudagraphs; on CUDA all; --quick: eager,fast)")
    p.add_argument("--dtypes", type=_csv(str), default=None,
                   help="comma-separated dtypes fp32,bf16,fp16 (default: fp32,bf16; on CUDA also fp16)")
    p.add_argument("--batch-sizes", type=_csv(int), default=None, help="comma-separated batch sizes (default: 1,8; --quick: 1,2)")
    p.add_argument("--device", default="cpu", help="torch device, cpu or cuda[:N] (default: cpu)")
    p.add_argument("--img-size", type=int, nargs="+", default=None, metavar="PX",
                   help="input side, or height width; multiples of 32 (default: 224; --quick: 64)")
    p.add_argument("--warmup", type=int, default=None, help="untimed rounds before timing (default: 5; --quick: 1)")
    p.add_argument("--iters", type=int, default=None, help="timed rounds (default: 30; --quick: 2)")
    p.add_argument("--threads", type=int, default=None,
                   help="intra-op CPU threads for PyTorch and ONNX Runtime (default: PyTorch's current setting)")
    p.add_argument("--checkpoint", default=None, metavar="CKPT.safetensors",
                   help="also benchmark this trained checkpoint (its bf16 metric agreement is meaningful)")
    p.add_argument("--seed", type=int, default=0, help="seed for random weights and inputs (default: 0)")
    p.add_argument("--quick", action="store_true",
                   help="tiny, fast settings for smoke tests (tiny model, 64 px, eager+fast, 2 iterations)")
    p.add_argument("--out", default=None, metavar="BENCH.json", help="write the rows here as JSON (default: none)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    p.set_defaults(func=handle)


def handle(args: argparse.Namespace) -> int:
    from fvitgrasp.cli.paths import check_output

    check_output(args.out, "file")
    import torch

    from fvitgrasp.benchmark.run import BenchmarkSpec, environment, format_table, run_benchmark, write_rows

    from fvitgrasp.devices import check_device

    check_device(args.device)
    if args.threads is not None and args.threads < 1:
        raise ValueError(f"--threads must be >= 1, found {args.threads}")
    cuda = args.device.startswith("cuda")
    quick = args.quick
    if args.img_size is None:
        img = (64, 64) if quick else (224, 224)
    elif len(args.img_size) == 1:
        img = (args.img_size[0], args.img_size[0])
    elif len(args.img_size) == 2:
        img = tuple(args.img_size)
    else:
        raise ValueError(f"--img-size takes one or two numbers, got {args.img_size}")
    default_backends = ["eager", "fast"] if quick else ["eager", "fast", "compile", "autotune", "onnxruntime"] + (["cudagraphs"] if cuda else [])
    spec = BenchmarkSpec(
        models=args.models or (["fvit_grasp_tiny"] if quick else ["fvit_grasp_s", "resnet50"]),
        backends=args.backends or default_backends,
        dtypes=args.dtypes or (["fp32", "bf16", "fp16"] if cuda else ["fp32", "bf16"]),
        batch_sizes=args.batch_sizes or ([1, 2] if quick else [1, 8]),
        device=args.device,
        img_size=img,
        warmup=args.warmup if args.warmup is not None else (1 if quick else 5),
        iters=args.iters if args.iters is not None else (2 if quick else 30),
        threads=args.threads,
        checkpoint=args.checkpoint,
        seed=args.seed,
    )
    if cuda and torch.cuda.is_available():
        torch.backends.cudnn.benchmark = True
    rows = run_benchmark(spec, show_progress=not args.no_progress)
    env = environment()
    print(f"# device {spec.device}, img {img[0]}x{img[1]}, threads {env['threads']}, torch {env['torch']}, "
          f"load avg {env['load_avg_1m']}, cuda {env['cuda']}, iters {spec.iters}")
    print(format_table(rows))
    for msg in spec.skipped:
        print(f"skipped: {msg}")
    bad = [r for r in rows if r.get("within_tolerance") is False]
    for r in bad:
        print(f"WARNING: {r['model']} {r['backend']} fp32 batch {r['batch']} deviates {r['max_abs_diff']:.2e} > 1e-4 from eager fp32")
    if args.out:
        path = write_rows(rows, args.out)
        print(f"wrote {len(rows)} rows to {path}")
    return 1 if bad else 0
