"""Draw a training run's validation accuracy against training wall time (docs figure).

    python docs/figures/learning_curve.py runs/drake_bin/logs/version_0/metrics.csv out.png \
        [--seconds-per-step S]

Time comes from the run's ``time/train_s_at_val`` column (logged by fvitgrasp.training since
TrainingClock); a run without it is drawn against ``step x --seconds-per-step`` (its mean).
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
    args = p.parse_args()
    steps, acc, iou, times = [], [], [], []
    with open(args.metrics) as f:
        for row in csv.DictReader(f):
            if row.get("val/accuracy"):
                steps.append(int(row["step"]))
                acc.append(float(row["val/accuracy"]))
                iou.append(float(row["val/best_iou"]))
                t = row.get("time/train_s_at_val")
                times.append(float(t) if t else None)
    if any(t is None for t in times):
        if args.seconds_per_step is None:
            raise SystemExit("the run logged no time/train_s_at_val: pass --seconds-per-step")
        times = [s * args.seconds_per_step for s in steps]
    minutes = [t / 60 for t in times]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(minutes, acc, "o-", ms=3, label="rectangle-metric accuracy")
    ax.plot(minutes, iou, "s--", ms=3, label="mean best IoU")
    ax.set_xlabel("training wall time (min)")
    ax.set_ylabel("validation")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title(args.title or f"final: accuracy {acc[-1]:.3f} at step {steps[-1]}")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)


if __name__ == "__main__":
    main()
