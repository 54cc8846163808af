"""Measure what survives what: Ctrl-C and SIGKILL at random moments, reruns, two runs at once.

For each long command (small settings, so the whole measurement takes ~15 min on two
cores) this script:

1. interrupts a run ``--repeats`` times with SIGINT (Ctrl-C) and ``--repeats`` times with
   SIGKILL, each at a random moment inside the run, and after each interruption checks
   that what is on disk is readable (no half-written file, no ``*.tmp`` left) and that a
   rerun with the same command finishes the job (for ``train``: with ``--resume``);
2. reruns the finished job with the same settings (nothing lost, nothing redone) and with
   other settings (refused, naming them);
3. starts two runs into one folder at once (one is refused, or both finish when the outputs
   are separate).

It prints a Markdown table (the one in ``docs/robustness.md``) and writes every observation
to ``--json``. Run from the repository root with the project's environment::

    FVITGRASP_DRAKE_MODELS=../shared/drake_models .venv/bin/python docs/survival.py \\
        --cornell ../shared/cornell_sample --work /tmp/survival --json /tmp/survival.json
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

FVITGRASP = [sys.executable, "-m", "fvitgrasp.cli.main"]


@dataclass
class Job:
    """One command under test: how to run it into a folder, and how to tell it is done."""

    name: str
    argv: list            # with {out} for the output folder / file
    other: list | None    # the same job with a setting changed (must be refused), or None
    done: callable        # (out) -> str | None: None when complete, else what is missing
    window: tuple         # (lo, hi) seconds after the start at which to interrupt
    resume_flag: list = field(default_factory=list)  # added to a rerun after an interruption
    shared_out: bool = True  # two at once into the same output?


def _run(argv, out, extra=(), timeout=900):
    cmd = FVITGRASP + [a.format(out=out) for a in argv] + list(extra)
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def _start(argv, out, log: Path):
    """Start a run with its output going to ``log`` (a pipe nobody reads could fill up and
    stall it)."""
    handle = open(log, "w")
    cmd = FVITGRASP + [a.format(out=out) for a in argv]
    return subprocess.Popen(cmd, stdout=handle, stderr=subprocess.STDOUT, text=True), handle


def _interrupt(argv, out, sig, at):
    log = out.parent / f"{out.name}.log"
    proc, handle = _start(argv, out, log)
    try:
        proc.wait(timeout=at)
        finished_first = True
    except subprocess.TimeoutExpired:
        finished_first = False
        proc.send_signal(sig)
    proc.wait(timeout=300)
    handle.close()
    return proc.returncode, log.read_text(errors="replace"), finished_first


def _tmp_files(out: Path) -> list[str]:
    root = out if out.is_dir() else out.parent
    return sorted(str(p) for p in root.rglob("*") if p.is_file() and (p.name.endswith(".tmp") or p.name.startswith("tmp")))


def _readable(out: Path) -> str | None:
    """None when every JSON under ``out`` parses and every .ckpt loads, else the first bad file."""
    import torch

    files = [out] if out.is_file() else list(out.rglob("*")) if out.exists() else []
    for p in files:
        if p.suffix == ".json":
            try:
                json.loads(p.read_text())
            except ValueError:
                return f"{p} does not parse"
        if p.suffix == ".ckpt":
            try:
                torch.load(p, map_location="cpu", weights_only=False)
            except Exception as exc:  # noqa: BLE001 -- any failure to load is the finding
                return f"{p} does not load ({type(exc).__name__})"
    return None


def _json_count_done(name: str, n: int, noun: str, count=len):
    """A ``done`` check: ``out/name`` holds ``count(json) >= n`` items."""
    def done(out: Path):
        path = out / name
        if not path.is_file():
            return f"no {name}"
        k = count(json.loads(path.read_text()))
        return None if k >= n else f"{k} of {n} {noun}"
    return done


def _episodes_done(n: int):
    return _json_count_done("episodes.json", n, "episodes")


def _scenes_done(n: int):
    return _json_count_done("manifest.json", n, "scenes", lambda m: len(m.get("scenes", {})))


def _train_done(steps: int):
    def done(out: Path):
        import torch

        path = out / "lightning" / "last.ckpt"
        if not path.is_file():
            return "no last.ckpt"
        step = torch.load(path, map_location="cpu", weights_only=False).get("global_step", 0)
        return None if step >= steps and (out / "best.safetensors").is_file() else f"step {step} of {steps}"
    return done


def _file_done(out: Path):
    return None if out.is_file() else "no output file"


def jobs(cornell: str, dataset: str) -> list[Job]:
    return [
        Job("train", ["train", "--dataset", cornell, "--model", "fvit_grasp_tiny", "--img-size", "64",
                      "--max-steps", "150", "--batch-size", "4", "--checkpoint-every", "10", "--num-workers", "0",
                      "--split", "all", "--no-progress", "--out", "{out}"],
            ["train", "--dataset", cornell, "--model", "fvit_grasp_tiny", "--img-size", "64", "--max-steps", "150",
             "--batch-size", "4", "--split", "all", "--split-seed", "7", "--no-progress", "--resume", "--out", "{out}"],
            _train_done(150), (6, 12), resume_flag=["--resume"]),
        Job("simulate --trials", ["simulate", "--trials", "4", "--seed", "500", "--out", "{out}"],
            ["simulate", "--trials", "4", "--seed", "500", "--drop", "centre", "--out", "{out}"],
            _episodes_done(4), (6, 16)),
        Job("simulate --generate-dataset", ["simulate", "--generate-dataset", "{out}", "--n-scenes", "8",
                                            "--workers", "1", "--seed-offset", "9000"],
            ["simulate", "--generate-dataset", "{out}", "--n-scenes", "8", "--workers", "1", "--seed-offset", "9000",
             "--n-looks", "1"],
            _scenes_done(8), (4, 9)),
        Job("compare", ["compare", "--trials", "2", "--seed", "500", "--out", "{out}"],
            ["compare", "--trials", "2", "--seed", "500", "--margin-px", "20", "--out", "{out}"],
            _episodes_done(4), (8, 16)),
        Job("evaluate", ["evaluate", "drake-bin", "--dataset", dataset, "--split", "all", "--out", "{out}/r.json"],
            None, lambda out: _file_done(out / "r.json"), (1.5, 3), shared_out=False),
        Job("benchmark", ["benchmark", "--quick", "--out", "{out}/b.json"],
            None, lambda out: _file_done(out / "b.json"), (2, 5), shared_out=False),
    ]


def measure(job: Job, work: Path, repeats: int, rng: random.Random) -> dict:
    row: dict = {"command": job.name, "interrupts": []}
    for sig in [signal.SIGINT] * repeats + [signal.SIGKILL] * repeats:
        out = work / f"{job.name.replace(' ', '_')}_{sig.name}_{len(row['interrupts'])}"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        at = rng.uniform(*job.window)
        rc, err, early = _interrupt(job.argv, out, sig, at)
        bad = _readable(out)
        tmp = _tmp_files(out)
        again = _run(job.argv, out, job.resume_flag)
        missing = job.done(out)
        row["interrupts"].append({
            "signal": sig.name, "at_s": round(at, 1), "finished_before": early, "rc": rc,
            "last_line": err.strip().splitlines()[-1] if err.strip() else "", "unreadable": bad, "tmp_left": tmp,
            "rerun_rc": again.returncode, "rerun_missing": missing,
            "rerun_last_line": (again.stderr.strip().splitlines() or [""])[-1]})
        print(f"  {job.name}: {sig.name} at {at:.1f} s -> rc {rc}; readable: {bad is None}; tmp left: {len(tmp)}; "
              f"rerun rc {again.returncode}, {'complete' if missing is None else missing}", flush=True)
    out = work / f"{job.name.replace(' ', '_')}_reruns"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    first = _run(job.argv, out)
    t0 = time.perf_counter()
    same = _run(job.argv, out, job.resume_flag)
    row["rerun_same"] = {"rc": same.returncode, "s": round(time.perf_counter() - t0, 1),
                         "stdout_first": (same.stdout.strip().splitlines() or [""])[0][:160],
                         "complete": job.done(out) is None, "first_rc": first.returncode}
    if job.other is not None:
        other = _run(job.other, out)
        row["rerun_other"] = {"rc": other.returncode, "stderr_last": (other.stderr.strip().splitlines() or [""])[-1][:240]}
    both_out = work / f"{job.name.replace(' ', '_')}_twice"
    shutil.rmtree(both_out, ignore_errors=True)
    both_out.mkdir(parents=True)
    outs = [both_out, both_out] if job.shared_out else [both_out / "a", both_out / "b"]
    for o in outs:
        o.mkdir(parents=True, exist_ok=True)
    started = [_start(job.argv, o, both_out.parent / f"{both_out.name}_{i}.log") for i, o in enumerate(outs)]
    for proc, handle in started:
        proc.wait(timeout=900)
        handle.close()
    logs = [(both_out.parent / f"{both_out.name}_{i}.log").read_text(errors="replace") for i in range(len(outs))]
    row["two_at_once"] = {"rcs": [p.returncode for p, _ in started],
                          "refusal": next((log.strip().splitlines()[-1][:200] for log, (p, _) in zip(logs, started)
                                           if p.returncode != 0 and log.strip()), ""),
                          "complete": all(job.done(o) is None for o in outs)}
    print(f"  {job.name}: rerun same rc {same.returncode}; other {row.get('rerun_other', {}).get('rc')}; "
          f"two at once rcs {row['two_at_once']['rcs']}", flush=True)
    return row


def table(rows: list[dict]) -> str:
    lines = ["| command | Ctrl-C (SIGINT) | SIGKILL | rerun, same settings | rerun, other settings | two at once |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        def cell(sig):
            runs = [i for i in r["interrupts"] if i["signal"] == sig and not i["finished_before"]]
            ok = sum(1 for i in runs if i["unreadable"] is None and not i["tmp_left"] and i["rerun_missing"] is None)
            return f"{ok}/{len(runs)}: readable, no temp files, the rerun completes"
        same = r["rerun_same"]
        other = r.get("rerun_other")
        two = r["two_at_once"]
        lines.append("| `{}` | {} | {} | rc {} in {} s{} | {} | {} |".format(
            r["command"], cell("SIGINT"), cell("SIGKILL"), same["rc"], same["s"],
            f" ({same['stdout_first']})" if same["stdout_first"].startswith("resuming") else "",
            f"refused (rc {other['rc']})" if other and other["rc"] != 0 else ("-" if not other else "NOT refused"),
            (f"one refused: {two['refusal']}" if two["refusal"] else "both finish") +
            ("" if two["complete"] else " (output incomplete)")))
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cornell", required=True, help="a Cornell-layout folder for train (e.g. ../shared/cornell_sample)")
    p.add_argument("--work", type=Path, default=Path("/tmp/survival"), help="scratch folder (emptied)")
    p.add_argument("--json", type=Path, default=None, help="write every observation here")
    p.add_argument("--repeats", type=int, default=2, help="interruptions per signal and command (default 2)")
    p.add_argument("--only", default=None, help="comma-separated command names to measure")
    p.add_argument("--seed", type=int, default=0, help="seed of the interruption moments")
    args = p.parse_args()
    shutil.rmtree(args.work, ignore_errors=True)
    args.work.mkdir(parents=True)
    rng = random.Random(args.seed)
    dataset = args.work / "evalset"
    gen = _run(["simulate", "--generate-dataset", str(dataset), "--n-scenes", "12", "--seed-offset", "9100"], dataset)
    if gen.returncode:
        print(gen.stderr, file=sys.stderr)
        return 1
    selected = jobs(os.path.abspath(args.cornell), str(dataset))
    if args.only:
        names = set(args.only.split(","))
        selected = [j for j in selected if j.name in names]
    rows = []
    for job in selected:
        print(f"{job.name}:", flush=True)
        rows.append(measure(job, args.work, args.repeats, rng))
        if args.json:
            args.json.write_text(json.dumps(rows, indent=2))
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
