"""``fvitgrasp compare``: geometric vs hybrid grasping on the same seeded scenes.

Each of the N scenes (object ``i % n_objects``, drop seed ``--seed + i // n_objects``,
whole-bin drops by default) is run by both methods, one after the other, the order
alternating from scene to scene so that machine load affects both alike. Both methods use
the same stopping rule: the antipodal search draws seeds at one density on its cloud
(0.12 per point, 30 to 120, a fifth as many again on upward faces: a detected region gets
fewer than a whole bin), keeps the best 100 candidates, checks them against the bins best ranked first until
as many pass as the planner will try (8; 3 in the hybrid's region, after which it widens to
the whole bin), and the planner tries those best first, stopping at the first that plans.
The method's part (cloud + detector + search) is reported inside start to plan (the
proposals before the first completed plan) and over every pick (re-picks included). Each
episode warms its station before the clock starts (a station that runs many picks has a
warm renderer and running controllers): the cold first frame (``t_first_render_s``) and
the first 0.2 s of simulated time (``t_station_warmup_s``) are recorded apart.

Writes into ``--out``: ``episodes.json`` (every record, both methods), ``compare.json``
(``{"geometric": S, "hybrid": S, "ratios": ...}``, each S shaped like ``summary.json``), a
Markdown table ``compare.md`` (with the 'fvitgrasp simulate' command that reruns each failed
graspable episode alone) and a plot ``compare.png``. An interrupted run resumes;
a rerun with other settings into the same folder is refused, naming them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fvitgrasp.cli.simulate import OBJECTS_HELP, add_detector_arguments
from fvitgrasp.pretrained import resolve_refiner

METHODS = ("geometric", "hybrid")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "compare",
        help="geometric vs hybrid (detector + geometry) grasping on the same seeded scenes",
        description=__doc__.replace("``", "'"),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--trials", type=int, required=True, help="number of scenes; each runs with both methods")
    p.add_argument("--seed", type=int, default=100,
                   help="first drop seed (default 100, apart from the synthetic training seeds 1000+)")
    p.add_argument("--objects", default=None, help=f"comma-separated objects (default all six: {OBJECTS_HELP})")
    p.add_argument("--drop", default="whole-bin", choices=["whole-bin", "centre"],
                   help="drop distribution (default whole-bin)")
    add_detector_arguments(p, detector_default="drake-bin")
    p.add_argument("--scenario", type=Path, default=None, help="scenario YAML to start from (default built-in)")
    p.add_argument("--out", type=Path, default=Path("compare_out"), help="output folder (default compare_out)")
    p.add_argument("--models", default=None,
                   help="local drake_models folder (default: $FVITGRASP_DRAKE_MODELS, else Drake downloads it)")
    p.set_defaults(func=handle)


def handle(args: argparse.Namespace) -> int:
    from fvitgrasp.cli.paths import check_output

    check_output(args.out, "dir")
    from fvitgrasp.sim.episode import limit_blas_threads

    limit_blas_threads()  # see its docstring: BLAS threads slowed the detector 2-4x
    import os

    from tqdm import tqdm

    from fvitgrasp.atomic import write_bytes_atomic
    from fvitgrasp.cli.simulate import (
        _layout_key,
        _load_done,
        _proposer,
        _scenario,
        check_settings,
        parse_objects,
        record_settings,
        run_settings,
        trial_plan,
    )
    from fvitgrasp.sim.models import DRAKE_MODELS_ENV, check_models_folder
    from fvitgrasp.sim.proposers import GeometricProposer

    if args.trials < 1:
        raise ValueError(f"--trials must be >= 1, found {args.trials}")
    if args.models:
        check_models_folder(args.models)
        os.environ[DRAKE_MODELS_ENV] = str(Path(args.models).resolve())
    objects = parse_objects(args.objects)
    args.method = "hybrid"

    from fvitgrasp.atomic import lock_folder

    out: Path = args.out
    with lock_folder(out, "compare"):  # released when the run ends, however it ends
        episodes_path = out / "episodes.json"
        settings = {method: run_settings(args, method) for method in METHODS}
        for method in METHODS:  # checked before the detector loads and compiles, recorded once it did
            check_settings(out, settings[method], episodes_path)
        proposers = {"hybrid": _proposer(args, "hybrid"), "geometric": GeometricProposer()}  # torch before VTK
        for method in METHODS:
            record_settings(out, settings[method])

        from fvitgrasp.sim.episode import EpisodeOptions, EpisodeTools, run_episode, write_json
        plan = trial_plan(objects, args.trials, args.seed)
        records = _load_done(episodes_path)
        done = {(r["object"], r["seed"], r["method"]) for r in records}
        todo = [(i, m) for i, (o, s) in enumerate(plan) for m in (METHODS if i % 2 == 0 else METHODS[::-1])
                if (o, s, m) not in done]
        if len(todo) < 2 * len(plan):
            print(f"resuming: {2 * len(plan) - len(todo)} of {2 * len(plan)} episodes already in {episodes_path}")
        tools: dict = {}
        bar = tqdm(todo, desc="episodes", unit="ep")
        for i, method in bar:
            name, seed = plan[i]
            scenario = _scenario(args, name, seed)
            layout = _layout_key(scenario)
            if layout not in tools:
                tools[layout] = EpisodeTools(scenario)
            rec = run_episode(scenario, proposers[method], tools=tools[layout], options=EpisodeOptions()).to_dict()
            records.append(rec)
            write_json(episodes_path, records)
            bar.set_postfix_str(f"{name} seed {seed} {method}: {'ok' if rec['success'] else 'fail'}")
        wanted = set(plan)
        selected = {m: [r for r in records if r["method"] == m and (r["object"], r["seed"]) in wanted] for m in METHODS}
        report = compare_report(selected)
        report["rerun"] = rerun_flags(args)
        det = proposers["hybrid"].predictor
        zoom_only = proposers["hybrid"].settings.zoom_on_object and getattr(det, "zooms", False)
        running = det.zoom_stage if zoom_only else det  # the stage the episodes ran (its backend)
        report["detector"] = {"name": args.detector, "backend": getattr(running, "backend", None),
                              "dtype": getattr(running, "dtype", None),
                              "backend_ms": dict(getattr(running, "backend_ms", {}) or {}),
                              "refiner": None if getattr(det, "refiner", None) is None else
                              str(resolve_refiner(args.detector, args.detector_refiner)),
                              "refiner_backend": getattr(getattr(det, "refiner", None), "backend", None),
                              "zoom_centre": args.zoom_centre if getattr(det, "zooms", False) else None,
                              "setup_s": round(getattr(det, "setup_s", 0.0), 2)}
        write_json(out / "compare.json", report)
        write_bytes_atomic(out / "compare.md", markdown_table(report) + "\n")
        plot_compare(out / "compare.png", report, selected)
        print(markdown_table(report))
        print(f"wrote {out / 'compare.json'}, {out / 'compare.md'}, {out / 'compare.png'}")
        return 0


STOPPING_RULE = ("both methods: antipodal seeds at one density on the searched cloud (0.12 per point, 30 to "
                 "120, and a fifth as many on upward faces), the best 100 candidates ranked "
                 "and checked against the bins best first until as many pass as the planner will try "
                 "(8; the hybrid's region 3, after which it widens to the whole bin), the planner tries "
                 "those best first and stops at the first that plans (when "
                 "none plans, the whole bin again for straight-down approaches only, 120 seeds); "
                 "renderer warmed and the station's first 0.2 s "
                 "simulated before the clock starts")


def compare_report(selected: dict[str, list[dict]]) -> dict:
    """``{"geometric": summary, "hybrid": summary, "ratios": ..., "stopping_rule": ...}``.

    Ratios are geometric / hybrid of the mean over the scenes both methods found graspable
    (paired on identical seeds): > 1 means the hybrid is faster.
    """
    import numpy as np

    from fvitgrasp.sim.episode import summarize

    report: dict = {m: summarize(rows) for m, rows in selected.items()}
    by_key = {m: {(r["object"], r["seed"]): r for r in rows} for m, rows in selected.items()}
    pairs = [(by_key["geometric"][k], by_key["hybrid"][k]) for k in by_key["geometric"]
             if k in by_key["hybrid"] and not by_key["geometric"][k].get("ungraspable")
             and not by_key["hybrid"][k].get("ungraspable")]
    ratios = {"n_pairs": len(pairs)}
    for key in ("t_start_to_plan_s", "t_method_to_plan_s", "t_method_s", "t_perception_s", "t_grasp_search_s",
                "t_planning_s", "n_points_processed", "n_grasp_candidates"):
        g = np.array([a.get(key) or 0.0 for a, _ in pairs], dtype=float)
        h = np.array([b.get(key) or 0.0 for _, b in pairs], dtype=float)
        if len(pairs) and h.mean() > 0:
            ratios[key] = float(g.mean() / h.mean())
        if key in ("t_start_to_plan_s", "t_method_to_plan_s", "t_method_s") and len(pairs) and np.median(h) > 0:
            ratios[f"{key}_median"] = float(np.median(g) / np.median(h))  # robust to a few slow plans
    report["ratios"] = ratios
    report["stopping_rule"] = STOPPING_RULE
    report["failed_graspable"] = [{"method": r["method"], "object": r["object"], "seed": r["seed"],
                                   "reason": r.get("reason", "")}
                                  for m in METHODS for r in selected.get(m, [])
                                  if not r["success"] and not r.get("ungraspable")]
    return report


def rerun_flags(args: argparse.Namespace) -> str:
    """The ``fvitgrasp simulate`` flags that rebuild one of this run's scenes as it ran
    here: episodes default to centre drops, a comparison to whole-bin ones."""
    flags = f"--drop {args.drop}"
    if args.scenario is not None:
        flags += f" --scenario {args.scenario}"
    if args.detector != "drake-bin":
        flags += f" --detector {args.detector}"
    return flags


def rerun_command(failure: dict, flags: str) -> str:
    """One failed episode again, alone and with its pictures."""
    return (f"fvitgrasp simulate --object {failure['object']} --seed {failure['seed']} "
            f"--method {failure['method']} {flags}".strip())


def _cell(summary: dict, key: str, scale: float = 1.0, fmt: str = "{:.3f}", stat: str = "mean") -> str:
    t = summary.get("times", {}).get(key) or summary.get("counts", {}).get(key)
    return fmt.format(t[stat] * scale) if t else "-"


def markdown_table(report: dict) -> str:
    """The comparison as a Markdown table (means per episode)."""
    from fvitgrasp.sim.episode import TURNED_DEG

    g, h, r = report["geometric"], report["hybrid"], report["ratios"]

    def rate(s, key, n_key):
        return f"{s[key]:.3f} ({round(s[key] * s[n_key])}/{s[n_key]})" if s.get(key) is not None else "-"

    def ratio(key):
        return f"{r[key]:.2f}x" if key in r else "-"

    rows = [
        ("success, all episodes", rate(g, "success_rate", "n_episodes"), rate(h, "success_rate", "n_episodes"), ""),
        ("success, graspable episodes", rate(g, "success_rate_graspable", "n_graspable"),
         rate(h, "success_rate_graspable", "n_graspable"), ""),
        ("start to plan (s)", _cell(g, "t_start_to_plan_s"), _cell(h, "t_start_to_plan_s"), ratio("t_start_to_plan_s")),
        ("cloud + detector + search, inside start to plan (s)", _cell(g, "t_method_to_plan_s"),
         _cell(h, "t_method_to_plan_s"), ratio("t_method_to_plan_s")),
        ("cloud + detector + search, every pick (s)", _cell(g, "t_method_s"), _cell(h, "t_method_s"),
         ratio("t_method_s")),
        ("perception: render + cloud (s)", _cell(g, "t_perception_s"), _cell(h, "t_perception_s"),
         ratio("t_perception_s")),
        ("detector inference (s)", _cell(g, "t_detector_s"), _cell(h, "t_detector_s"), ""),
        ("grasp search (s)", _cell(g, "t_grasp_search_s"), _cell(h, "t_grasp_search_s"), ratio("t_grasp_search_s")),
        ("motion planning (s)", _cell(g, "t_planning_s"), _cell(h, "t_planning_s"), ratio("t_planning_s")),
        ("detector + grasp search + planning, the longest episode (s)",
         _cell(g, "t_grasp_search_plus_planning_s", stat="max"), _cell(h, "t_grasp_search_plus_planning_s", stat="max"),
         ""),
        ("cold first render, apart (s)", _cell(g, "t_first_render_s"), _cell(h, "t_first_render_s"), ""),
        ("station warm-up, apart (s)", _cell(g, "t_station_warmup_s"), _cell(h, "t_station_warmup_s"), ""),
        ("depth pixels lifted", _cell(g, "n_points_processed", fmt="{:.0f}"),
         _cell(h, "n_points_processed", fmt="{:.0f}"), ratio("n_points_processed")),
        ("grasp candidates evaluated", _cell(g, "n_grasp_candidates", fmt="{:.1f}"),
         _cell(h, "n_grasp_candidates", fmt="{:.1f}"), ""),
        ("fallbacks to the whole bin", str(g.get("n_fallbacks", 0)), str(h.get("n_fallbacks", 0)), ""),
        ("objects tipped off a wall", str(g.get("n_tips", 0)), str(h.get("n_tips", 0)), ""),
        ("straight-down searches after nothing planned", str(g.get("n_straight_down", 0)),
         str(h.get("n_straight_down", 0)), ""),
        (f"picks that turned > {TURNED_DEG:g} deg in the pads at the lift (true poses)", str(g.get("n_turned_picks", 0)),
         str(h.get("n_turned_picks", 0)), ""),
    ]
    lines = ["| per episode (mean) | geometric | hybrid | geometric / hybrid |", "|---|---|---|---|"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    lines.append(f"\n{r['n_pairs']} scenes graspable for both methods (ratios over them"
                 + (f"; of the medians: start to plan {r['t_start_to_plan_s_median']:.2f}x, cloud + detector + "
                    f"search inside it {r['t_method_to_plan_s_median']:.2f}x, every pick {r['t_method_s_median']:.2f}x"
                    if "t_method_to_plan_s_median" in r else "")
                 + f"). Stopping rule: {report['stopping_rule']}.")
    failed = report.get("failed_graspable") or []
    if failed:
        lines.append("\nGraspable episodes that failed (each command reruns one alone, with its pictures):")
        lines += [f"- {f['method']}, {f['object']} seed {f['seed']}: {f['reason']}. "
                  f"`{rerun_command(f, report.get('rerun', ''))}`" for f in failed]
    det = report.get("detector")
    if det:
        refined = f" refined by {det['refiner']}" if det.get("refiner") else ""
        if det.get("zoom_centre") == "object":
            refined = (f" (its zoom stage {det['refiner']} alone, cropped about the object's visible centre)"
                       if det.get("refiner") else "")
        elif det.get("zoom_centre") == "first-stage":
            refined += ", about the first stage's prediction"
        timed = {k: v for k, v in (det.get("backend_ms") or {}).items() if isinstance(v, (int, float))}
        chosen = (" (chosen as the fastest on one image: " + ", ".join(f"{k} {v:.1f} ms" for k, v in timed.items())
                  + ")") if len(timed) > 1 else ""
        setup = det.get("setup_s", 0.0)
        lines.append(f"Detector {det['name']}{refined}, run {det['backend']}"
                     + (f" in {det['dtype']}" if det.get("dtype") else "") + chosen
                     + (f", prepared once before the first episode ({setup:.1f} s, not in any episode)."
                        if setup else "."))
    return "\n".join(lines)


def plot_compare(path: Path, report: dict, selected: dict[str, list[dict]]) -> None:
    """Success per method (all / graspable) and the per-episode wall times side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fvitgrasp.atomic import write_figure_atomic

    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1, 2.4]})
    x = range(len(METHODS))
    for k, (key, label) in enumerate((("success_rate", "all episodes"), ("success_rate_graspable", "graspable"))):
        vals = [report[m].get(key) or 0.0 for m in METHODS]
        a.bar([i + 0.38 * k for i in x], vals, width=0.36, label=label, color=("0.65", "0.3")[k])
    a.set_xticks([i + 0.19 for i in x], METHODS)
    a.set_ylim(0, 1.05)
    a.set_ylabel("success rate")
    a.legend(loc="lower right")
    a.set_title("success")
    keys = ["t_start_to_plan_s", "t_method_to_plan_s", "t_method_s", "t_perception_s", "t_detector_s",
            "t_grasp_search_s", "t_planning_s"]
    data, pos, colours = [], [], []
    for j, key in enumerate(keys):
        for k, m in enumerate(METHODS):
            data.append([r.get(key) or 0.0 for r in selected[m] if not r.get("ungraspable")] or [0.0])
            pos.append(3 * j + k)
            colours.append("tab:blue" if m == "geometric" else "tab:orange")
    parts = b.boxplot(data, positions=pos, widths=0.8, patch_artist=True, showfliers=False)
    for patch, c in zip(parts["boxes"], colours):
        patch.set_facecolor(c)
    names = {"t_method_to_plan_s": "method, to plan", "t_method_s": "method, every pick"}
    b.set_xticks([3 * j + 0.5 for j in range(len(keys))], [names.get(k, k[2:-2].replace("_", " ")) for k in keys],
                 rotation=15)
    b.set_ylabel("wall time per episode (s)")
    b.set_title("blue: geometric, orange: hybrid (graspable episodes)")
    fig.tight_layout()
    write_figure_atomic(path, fig)
    plt.close(fig)
