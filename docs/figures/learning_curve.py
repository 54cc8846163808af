"""Draw a training run's validation accuracy against training wall time (docs figure).

    python docs/figures/learning_curve.py runs/drake_bin/logs/version_0/metrics.csv out.png \
        [--seconds-per-step S] [--then runs/drake_bin_ft/logs/version_0/metrics.csv ...] \
        [--held-out 377:0.958 1500:0.973 --held-out-label "held-out, 1062 scenes"]

Time comes from the run's ``time/train_s_at_val`` column (logged by fvitgrasp.training since
TrainingClock); a run without it is drawn against ``step x --seconds-per-step`` (its mean).
``--then`` appends later stages (a fine-tuning run started with ``train --init``) after the
first one's last time, each in its own colour, with a line where it starts. ``--held-out
STEP:ACC`` marks the accuracy of an exported checkpoint of the (last) run at that step on
held-out scenes (a star, at the step's time from the run's ``time/train_s`` rows).
"""

from __future__ import annotations

import argparse
import csv

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("metrics")
    p.add_argument("out")
    p.add_argument("--seconds-per-step", type=float, default=None)
    p.add_argument("--title", default="")
    p.add_argument("--then", nargs="*", default=[], metavar="METRICS",
                   help="metrics.csv of later stages, drawn after this one")
    p.add_argument("--labels", nargs="*", default=[], help="one label per stage")
    p.add_argument("--held-out", nargs="*", default=[], metavar="STEP:ACC",
                   help="held-out accuracy of the last run's checkpoint at STEP")
    p.add_argument("--held-out-label", default="held-out scenes")
    p.add_argument("--ylim", nargs=2, type=float, default=(0.0, 1.0), metavar=("LO", "HI"))
    args = p.parse_args()
    fig, ax = plt.subplots(figsize=(7, 4))
    offset = 0.0
    for k, path in enumerate([args.metrics, *args.then]):
        steps, acc, iou, minutes = read_stage(path, args.seconds_per_step)
        minutes = [offset + m for m in minutes]
        label = args.labels[k] if k < len(args.labels) else f"stage {k + 1}"
        tag = f"{label}: " if args.then else ""
        if k:
            ax.axvline(offset, color="grey", lw=0.8, ls=":")
        ax.plot(minutes, acc, "o-", ms=3, color=f"C{2 * k}", label=f"{tag}rectangle-metric accuracy")
        ax.plot(minutes, iou, "s--", ms=3, color=f"C{2 * k + 1}", label=f"{tag}mean best IoU")
        stage_offset, offset = offset, minutes[-1]
    if args.held_out:
        marks = [parse_mark(m) for m in args.held_out]
        clock = read_clock(path)
        xs = [stage_offset + step_minutes(clock, step) for step, _ in marks]
        ax.plot(xs, [a for _, a in marks], "*", ms=12, color="black", label=args.held_out_label)
        for x, (step, a) in zip(xs, marks):
            ax.annotate(f"step {step}: {a:.3f}", (x, a), textcoords="offset points", xytext=(-40, -14), fontsize=8)
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("validation")
    ax.set_ylim(*args.ylim)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(args.title or f"final: accuracy {acc[-1]:.3f} at step {steps[-1]}")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)


def read_stage(path: str, seconds_per_step: float | None):
    """(steps, accuracy, best IoU, minutes) of one run's validation rows."""
    steps, acc, iou, times = [], [], [], []
    with open(path) as f:
        for row in csv.DictReader(f):
            if row.get("val/accuracy"):
                steps.append(int(row["step"]))
                acc.append(float(row["val/accuracy"]))
                iou.append(float(row["val/best_iou"]))
                t = row.get("time/train_s_at_val")
                times.append(float(t) if t else None)
    if not steps:
        raise SystemExit(f"{path}: no validation rows (val/accuracy) in this log")
    if any(t is None for t in times):
        if seconds_per_step is None:
            raise SystemExit(f"{path}: the run logged no time/train_s_at_val: pass --seconds-per-step")
        times = [s * seconds_per_step for s in steps]
    return steps, acc, iou, [t / 60 for t in times]


def parse_mark(text: str) -> tuple[int, float]:
    try:
        step, acc = text.split(":")
        return int(step), float(acc)
    except ValueError:
        raise SystemExit(f"--held-out {text!r}: expected STEP:ACCURACY, e.g. 1500:0.973") from None


def read_clock(path: str) -> list[tuple[int, float]]:
    """(step, training seconds) of a run's ``time/train_s`` rows."""
    with open(path) as f:
        return [(int(r["step"]), float(r["time/train_s"])) for r in csv.DictReader(f) if r.get("time/train_s")]


def step_minutes(clock: list[tuple[int, float]], step: int) -> float:
    """Training minutes at ``step``, interpolated (extrapolated past the last row at its rate)."""
    import numpy as np

    steps, secs = np.array(clock, dtype=float).T
    if step <= steps[-1]:
        return float(np.interp(step, steps, secs)) / 60
    rate = secs[-1] / steps[-1]
    return float(secs[-1] + (step - steps[-1]) * rate) / 60


if __name__ == "__main__":
    main()
