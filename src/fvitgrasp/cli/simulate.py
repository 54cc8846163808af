"""``fvitgrasp simulate``: simulated bin picking in Drake (one episode or seeded trials).

One episode (``--object NAME --seed S``) prints the outcome and the times and writes its
pictures and Meshcat replay; ``--trials N`` runs N seeded episodes over the objects (object
``i % 6``, seed ``--seed + i // 6``, so 60 trials are 6 objects x 10 seeds). Both write
``episodes.json`` (a list of records) and ``summary.json`` (success rate, per object, time
statistics) into ``--out``; trials also write ``summary.png``. ``episodes.json`` is rewritten
after every episode, and a rerun with the same ``--out`` skips the episodes already there, so
an interrupted run resumes.

``--method hybrid`` runs the detector (``--detector``, default the shipped ``drake-bin``) on the
source camera's RGB image first and builds the point cloud only from the depth pixels of its
predicted region (grown by ``--margin-px``, between the bin's floor and a little above its
rim); the antipodal search runs there, with the whole bin as recorded fallback (``n_region_fallbacks``). An
object no two-finger grasp can hold in its resting pose ends the episode as ``ungraspable``;
one lying against a bin wall with no room for a finger beside it is tipped away from the wall
with the closed fingertips first, then looked at again (``n_tips``). When none of a pick's
candidates plans, the whole bin is searched once more for straight-down approaches only, the
arm's most reachable ones (``n_straight_down``).
``summary_<method>.json`` is written next to ``summary.json``, so both methods can share
``--out``; a rerun with other settings into an ``--out`` is refused, naming them.
``fvitgrasp compare`` runs both methods on the same scenes.

``--generate-dataset DIR --n-scenes N`` renders a synthetic grasp dataset in the Cornell
layout instead of running episodes (``fvitgrasp.sim.synthetic``: whole-bin drops, every
distinct feasible grasp as a positive, lights / floor colours / camera jitter, object masks;
``--workers N``, ``--shard i/K``; resumable), which ``fvitgrasp train --dataset DIR`` reads.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from fvitgrasp.cli.refiner import add_refiner_argument

OBJECTS_HELP = ("003_cracker_box, 004_sugar_box, 005_tomato_soup_can, 006_mustard_bottle, "
                "009_gelatin_box, 010_potted_meat_can")


DEFAULT_DETECTOR = "drake-bin"  # the hybrid's detector when --detector is not given


def add_detector_arguments(p: argparse.ArgumentParser, detector_default: str | None) -> None:
    """The hybrid method's options, shared by ``simulate`` and ``compare``."""
    p.add_argument("--detector", default=detector_default,
                   help="hybrid: grasp detector, a checkpoint from fvitgrasp train or a shipped name "
                        "(default: drake-bin, the detector trained on this station's scenes)")
    p.add_argument("--detector-device", default="cpu", help="hybrid: torch device of the detector (default cpu)")
    p.add_argument("--detector-backend", choices=("auto", "fast", "compile", "onnxruntime", "onnxruntime-int8"),
                   default="auto",
                   help="hybrid: how the detector runs, chosen once before the first episode and not "
                        "timed in any: auto builds the candidates this machine suits (the fast torch copy; "
                        "ONNX Runtime, and with --detector-dtype auto ONNX Runtime with int8 linears; "
                        "torch.compile where it can win: a GPU, or a CPU with native bf16 or AVX-512), "
                        "times each on one image and keeps the fastest (a few seconds; with torch.compile "
                        "15-130 s on 2 cores); or name one (default auto)")
    p.add_argument("--detector-compile", action=argparse.BooleanOptionalAction, default=None,
                   help="hybrid: the same as --detector-backend compile (--no-detector-compile: fast)")
    p.add_argument("--detector-dtype", choices=("fp32", "bf16", "auto"), default="auto",
                   help="hybrid: the detector's arithmetic; auto is bf16 where the device computes it "
                        "natively (AVX512-BF16 / AMX CPUs, recent GPUs), else fp32, and lets "
                        "--detector-backend auto try int8 linears on ONNX Runtime (default auto)")
    add_refiner_argument(p, "--detector-refiner", "hybrid: ")
    p.add_argument("--zoom-centre", choices=("object", "first-stage"), default="object",
                   help="hybrid: where the detector's zoom stage crops: about the object's visible "
                        "centre, which the look's depth points already give (object: the first stage "
                        "does not run, half the inference), or about the first stage's prediction "
                        "(first-stage); without a refiner the one stage sees the whole image "
                        "(default object)")
    p.add_argument("--margin-px", type=float, default=12.0,
                   help="hybrid: pixels added on every side of the predicted rectangle (default 12)")
    p.add_argument("--min-region-points", type=int, default=15,
                   help="hybrid: fewer cloud points in the region -> whole bin (default 15)")
    p.add_argument("--region-seeds", type=int, default=None,
                   help="hybrid: at most this many antipodal seeds in the predicted region (default: "
                        "the geometric search's 120; fewer on a small region, 0.12 per cloud point)")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulated bin picking in Drake (one episode or seeded trials)",
        description=__doc__.replace("``", "'"),  # the docstring's literals, as plain quotes
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--object", default=None,
                   help=f"object for one episode (default: the --scenario file's, else 006_mustard_bottle); "
                        f"one of {OBJECTS_HELP}")
    p.add_argument("--seed", type=int, default=None,
                   help="seed of the object's random drop (default: the --scenario file's, else 0); with "
                        "--trials the first seed (default 0)")
    p.add_argument("--trials", type=int, default=0,
                   help="run N seeded episodes over the objects instead of one (default 0: one episode)")
    p.add_argument("--objects", default=None,
                   help="comma-separated objects for --trials (default: all six)")
    p.add_argument("--method", default="geometric", choices=["geometric", "hybrid"],
                   help="grasp method (default geometric: antipodal search on the whole bin's cloud; "
                        "hybrid: the cloud of only the region --detector predicts, searched the same way)")
    add_detector_arguments(p, detector_default=None)
    p.add_argument("--generate-dataset", type=Path, default=None, metavar="DIR",
                   help="render a synthetic Cornell-layout dataset into DIR instead of running episodes")
    p.add_argument("--n-scenes", type=int, default=100, help="--generate-dataset: scenes to render (default 100)")
    p.add_argument("--first-scene", type=int, default=0,
                   help="--generate-dataset: index of the first scene, pcdXXXX (default 0)")
    p.add_argument("--seed-offset", type=int, default=1000,
                   help="--generate-dataset: drop seed of scene i is offset + i // n_objects (default 1000, "
                        "apart from the trials' seeds 0-9)")
    p.add_argument("--max-positives", "--top-k", dest="max_positives", type=int, default=24,
                   help="--generate-dataset: at most this many positives per scene: the distinct feasible "
                        "grasps, best first (default 24)")
    p.add_argument("--label-grasps", type=int, default=400,
                   help="--generate-dataset: the sampler's best antipodal candidates per scene that are "
                        "checked against the bins; the distinct feasible ones are the positives (default 400; "
                        "the shipped drake-bin data: 100)")
    p.add_argument("--label-search", choices=("episode", "v1"), default="episode",
                   help="--generate-dataset: which checks make a candidate a positive: episode (default), the "
                        "episodes' own filters (6 mm from the bins, pads below the object's top, no wall "
                        "between the jaws, straight-down approaches on top faces; scenes an episode ends as "
                        "ungraspable are skipped), or v1, those the shipped drake-bin data was made with "
                        "(docs/simulation.md, 'Synthetic dataset')")
    p.add_argument("--n-negatives", type=int, default=3,
                   help="--generate-dataset: negative (rejected) rectangles per scene (default 3)")
    p.add_argument("--camera-jitter", type=float, default=0.02,
                   help="--generate-dataset: +- metres of random camera displacement per scene "
                        "(default 0.02; 0: the episodes' camera)")
    p.add_argument("--n-looks", type=int, default=8,
                   help="--generate-dataset: lighting / floor-colour set-ups the scenes draw from "
                        "(default 8; 0: the episodes' look)")
    p.add_argument("--workers", type=int, default=1,
                   help="--generate-dataset: rendering processes on this machine (default 1)")
    p.add_argument("--shard", default=None, metavar="i/K",
                   help="--generate-dataset: render only scenes with index %% K == i (0 <= i < K), "
                        "for a cluster's job array; join with 'fvitgrasp dataset merge DIR'")
    p.add_argument("--drop", default=None, choices=["whole-bin", "centre"],
                   help="where the object is dropped: whole-bin (anywhere on the floor, against walls, "
                        "in corners) or centre (+-6 cm, the first release's). Default: whole-bin for "
                        "--generate-dataset, the scenario's (centre) for episodes")
    p.add_argument("--scenario", type=Path, default=None,
                   help="scenario YAML to start from (default: the built-in layout); "
                        "--object/--seed override its object and seed")
    p.add_argument("--out", type=Path, default=Path("sim_out"),
                   help="output folder for episodes.json, summary.json, pictures (default sim_out)")
    p.add_argument("--no-pictures", action="store_true",
                   help="one episode: skip the PNG pictures (default: write them)")
    p.add_argument("--no-meshcat", action="store_true",
                   help="one episode: skip the Meshcat HTML replay (default: write it)")
    p.add_argument("--pictures", action="store_true",
                   help="trials: also write pictures for every episode (default: off)")
    p.add_argument("--models", default=None,
                   help="local drake_models folder (default: $FVITGRASP_DRAKE_MODELS, else Drake downloads it)")
    p.set_defaults(func=handle)


def _scenario(args, object_name: str, seed: int):
    from fvitgrasp.sim.scenario import Scenario

    if args.scenario is not None:
        base = Scenario.from_yaml(args.scenario).to_dict()
        base.update(object=object_name, seed=seed)
        scenario = Scenario.from_dict(base, source=str(args.scenario))
    else:
        scenario = Scenario(object_name, seed)
    if getattr(args, "drop", None) is not None:
        import dataclasses

        scenario = dataclasses.replace(scenario, drop=dataclasses.replace(scenario.drop, distribution=args.drop))
    return scenario


def _load_done(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc}); move it away to start afresh") from None
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a list of episode records, found {type(data).__name__}")
    for i, rec in enumerate(data):
        if not isinstance(rec, dict):
            raise ValueError(f"{path}: record [{i}] is a {type(rec).__name__}, not an episode record")
        for key, kind in (("object", str), ("seed", int), ("method", str), ("success", bool)):
            if key not in rec:
                raise ValueError(f"{path}: record [{i}] has no {key!r}; move the file away to start afresh")
            if not isinstance(rec[key], kind) or (kind is int and isinstance(rec[key], bool)):
                raise ValueError(f"{path}: record [{i}] {key!r} must be {kind.__name__}, "
                                 f"found {rec[key]!r}")
    return data


def handle(args) -> int:
    from fvitgrasp.cli.paths import check_output

    check_output(args.out, "dir")
    check_output(getattr(args, "generate_dataset", None), "dir", "--generate-dataset")
    from fvitgrasp.sim.episode import limit_blas_threads

    limit_blas_threads()  # see its docstring: BLAS threads slowed the detector 2-4x
    import os

    from fvitgrasp.sim.models import DRAKE_MODELS_ENV, check_models_folder, get_object

    if args.models:
        check_models_folder(args.models)
        os.environ[DRAKE_MODELS_ENV] = str(Path(args.models).resolve())
    if args.trials < 0:
        raise ValueError(f"--trials must be >= 0, found {args.trials}")
    if args.object is not None:
        get_object(args.object)  # unknown names list the known ones
    if args.trials and args.object is not None:
        raise ValueError("give either --object (one episode) or --trials N, not both")
    objects = parse_objects(args.objects)

    if args.generate_dataset is not None:
        return _generate(args, objects)
    if args.objects and not args.trials:
        raise ValueError("--objects chooses the objects of --trials (or --generate-dataset); "
                         "one episode takes --object NAME")
    from fvitgrasp.atomic import lock_folder

    out: Path = args.out
    with lock_folder(out, "simulate"):  # released when the run ends, however it ends
        episodes_path, summary_path = out / "episodes.json", out / "summary.json"
        settings = run_settings(args, args.method)
        # checked before the detector loads and compiles (~20 s), recorded once it did
        check_settings(out, settings, episodes_path)
        proposer = _proposer(args)
        record_settings(out, settings)

        from fvitgrasp.sim.episode import EpisodeOptions, EpisodeTools, run_episode, summarize, write_json

        file_object, file_seed = _scenario_file_choice(args)
        if not args.trials:
            name = args.object or file_object or "006_mustard_bottle"
            seed = args.seed if args.seed is not None else (file_seed if file_seed is not None else 0)
            scenario = _scenario(args, name, seed)
            scenario.to_yaml(out / "scenario.yaml")
            opts = EpisodeOptions(out_dir=out, pictures=not args.no_pictures, meshcat_html=not args.no_meshcat)
            rec = run_episode(scenario, proposer, options=opts).to_dict()
            records = [r for r in _load_done(episodes_path)
                       if (r["object"], r["seed"], r["method"]) != (rec["object"], rec["seed"], rec["method"])]
            records.append(rec)
            write_json(episodes_path, records)
            write_json(summary_path, summarize(records))
            write_json(out / f"summary_{proposer.name}.json", summarize([r for r in records if r["method"] == proposer.name]))
            _print_episode(rec)
            print(f"wrote {episodes_path}, {summary_path}" + (f" and {len(rec['pictures'])} pictures" if rec["pictures"] else ""))
            return 0

        from tqdm import tqdm

        plan = trial_plan(objects, args.trials, args.seed if args.seed is not None else 0)
        records = _load_done(episodes_path)
        done = {(r["object"], r["seed"], r["method"]) for r in records}
        todo = [(o, s) for o, s in plan if (o, s, proposer.name) not in done]
        if len(todo) < len(plan):
            print(f"resuming: {len(plan) - len(todo)} of {len(plan)} episodes already in {episodes_path}")
        tools = {}
        bar = tqdm(todo, desc="episodes", unit="ep")
        for name, seed in bar:
            scenario = _scenario(args, name, seed)
            layout = _layout_key(scenario)
            if layout not in tools:
                tools[layout] = EpisodeTools(scenario)
            opts = EpisodeOptions(out_dir=out if args.pictures else None, pictures=args.pictures)
            rec = run_episode(scenario, proposer, tools=tools[layout], options=opts).to_dict()
            records.append(rec)
            write_json(episodes_path, records)
            ok = sum(r["success"] for r in records)
            bar.set_postfix_str(f"{ok}/{len(records)} ok")
        selected = [r for r in records if (r["object"], r["seed"]) in set(plan) and r["method"] == proposer.name]
        summary = summarize(selected)
        write_json(summary_path, summary)
        write_json(out / f"summary_{proposer.name}.json", summary)
        _plot_summary(out / "summary.png", summary, selected)
        _print_summary(summary)
        print(f"wrote {episodes_path}, {summary_path}, {out / 'summary.png'}")
        return 0


def parse_objects(text: str | None) -> list[str]:
    """``--objects a,b``: the named objects (checked against the catalogue); None: all six."""
    from fvitgrasp.sim.models import get_object, object_names

    if text is None:
        return object_names()
    objects = [o.strip() for o in text.split(",") if o.strip()]
    if not objects:
        raise ValueError(f"--objects {text!r} names no object; one or more of {OBJECTS_HELP}")
    for o in objects:
        get_object(o)  # unknown names list the known ones
    return objects


def _scenario_file_choice(args) -> tuple[str | None, int | None]:
    """The object and seed a ``--scenario`` file names (they count unless --object / --seed)."""
    if args.scenario is None:
        return None, None
    from fvitgrasp.sim.scenario import Scenario

    scenario = Scenario.from_yaml(args.scenario)
    return scenario.object, scenario.seed


def trial_plan(objects: list[str], n: int, first_seed: int = 0) -> list[tuple[str, int]]:
    """Episode ``i`` of ``n``: object ``i % len(objects)``, drop seed ``first_seed + i // len(objects)``."""
    if not objects:
        raise ValueError("no objects to run (--objects was empty)")
    return [(objects[i % len(objects)], first_seed + i // len(objects)) for i in range(n)]


def run_settings(args, method: str) -> dict:
    """Every setting that changes an episode of ``method`` ("geometric" or "hybrid"), as
    recorded beside ``episodes.json``."""
    import hashlib

    settings = {"method": method, "drop": args.drop,
                "scenario": None if args.scenario is None else hashlib.sha256(Path(args.scenario).read_bytes()).hexdigest()}
    if method == "hybrid":
        import torch

        from fvitgrasp.inference import resolve_dtype
        from fvitgrasp.pretrained import resolve_checkpoint, resolve_refiner

        name = args.detector or DEFAULT_DETECTOR
        detector = resolve_checkpoint(name)
        refiner = resolve_refiner(name, args.detector_refiner)
        settings.update(detector=hashlib.sha256(Path(detector).read_bytes()).hexdigest(),
                        detector_refiner=None if refiner is None else
                        hashlib.sha256(resolve_checkpoint(refiner).read_bytes()).hexdigest(),
                        detector_dtype=resolve_dtype(args.detector_dtype, torch.device(args.detector_device)),
                        zoom_centre=args.zoom_centre if refiner is not None else None,
                        margin_px=args.margin_px, min_region_points=args.min_region_points,
                        region_seeds=args.region_seeds)
    return settings


def _settings_path(out: Path, settings: dict) -> Path:
    return out / f"settings_{settings['method']}.json"  # one file per method: both share a folder


def check_settings(out: Path, settings: dict, episodes_path: Path) -> None:
    """Refuse to add episodes run with other settings to an output folder (naming them);
    :func:`record_settings` writes them once the run can start."""
    path = _settings_path(out, settings)
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: not valid JSON ({exc}); move it away to start afresh") from None
        changed = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
        if changed:
            raise ValueError(f"{out} holds {settings['method']} episodes run with other settings "
                             f"({', '.join(f'{k}: {old.get(k)!r} there, {settings.get(k)!r} now' for k in changed)}); "
                             "use another --out or the same settings")


def record_settings(out: Path, settings: dict) -> None:
    """Record ``settings`` beside the episodes (see :func:`check_settings`)."""
    from fvitgrasp.sim.episode import write_json

    write_json(_settings_path(out, settings), settings)


def _generate(args, objects) -> int:
    from fvitgrasp.sim.synthetic import SyntheticConfig, generate_dataset, manifest_name, parse_shard

    if args.trials:
        raise ValueError("give either --generate-dataset DIR or --trials N, not both")
    shard = parse_shard(args.shard)
    base = _scenario(args, objects[0], 0) if args.scenario is not None else None
    config = SyntheticConfig(objects=tuple(objects), seed_offset=args.seed_offset,
                             drop=args.drop or "whole-bin", max_positives=args.max_positives,
                             label_grasps=args.label_grasps, label_search=args.label_search,
                             n_negatives=args.n_negatives, camera_jitter=args.camera_jitter,
                             n_looks=args.n_looks, base_scenario=base)
    from fvitgrasp.atomic import lock_folder

    # shards of one set may run at once (each has its own manifest); the same shard twice may not
    with lock_folder(args.generate_dataset, "simulate --generate-dataset", f".fvitgrasp-{manifest_name(shard)}.lock"):
        manifest = generate_dataset(args.generate_dataset, args.n_scenes, config, first_scene=args.first_scene,
                                    workers=args.workers, shard=shard)
    stems = [f"pcd{i:04d}" for i in range(args.first_scene, args.first_scene + args.n_scenes)]
    rows = [manifest["scenes"][s] for s in stems if s in manifest["scenes"]]
    written = [r for r in rows if "skipped" not in r]
    rate = manifest.get("last_run", {}).get("scenes_per_s")
    n_ungraspable = sum(r.get("skipped", "").startswith("ungraspable") for r in rows)
    n_unlabelled = len(rows) - len(written) - n_ungraspable
    print(f"{len(written)} scenes written, {n_ungraspable} skipped as ungraspable (an episode ends them before "
          f"any search), {n_unlabelled} skipped with no feasible grasp, in {args.generate_dataset}; "
          f"{sum(r['n_positives'] for r in written)} positive and "
          f"{sum(r['n_negatives'] for r in written)} negative rectangles"
          + (f"; {rate} scenes/s with {args.workers} worker(s)" if rate else "")
          + f"; see {manifest_name(shard)}")
    return 0


def _proposer(args, method: str | None = None):
    """The grasp proposer of ``method`` (default ``--method``); for hybrid the detector is
    loaded once (and run once on a blank image, so torch's start-up is not timed in the
    first episode), before any VTK render in this process."""
    from fvitgrasp.sim.proposers import GeometricProposer, HybridProposer

    method = method or args.method
    hybrid_only = {"--detector": args.detector is not None, "--region-seeds": args.region_seeds is not None,
                   "--detector-refiner": args.detector_refiner != "auto",
                   "--zoom-centre": args.zoom_centre != "object"}
    if method != "hybrid":
        given = [k for k, v in hybrid_only.items() if v]
        if given:
            raise ValueError(f"{', '.join(given)} only apply to --method hybrid")
        return GeometricProposer()
    if args.detector is None:
        args.detector = DEFAULT_DETECTOR
    from fvitgrasp.pretrained import resolve_checkpoint

    checkpoint = resolve_checkpoint(args.detector)  # a wrong name fails before torch loads
    import numpy as np

    from fvitgrasp.inference import GraspDetector
    from fvitgrasp.sim.grasping import GraspSearchSettings
    from fvitgrasp.sim.hybrid import HybridSettings

    if args.region_seeds is not None and args.region_seeds < 1:
        raise ValueError(f"--region-seeds must be >= 1, found {args.region_seeds}")
    from fvitgrasp.devices import check_device

    check_device(args.detector_device, "--detector-device")
    from fvitgrasp.pretrained import resolve_refiner

    # the zoom stage alone about the object's centre: the first stage never runs, so only
    # the zoom stage is made fast (compiled, exported)
    zoom_only = args.zoom_centre == "object" and resolve_refiner(checkpoint, args.detector_refiner) is not None
    backend = detector_backend(args)
    detector = GraspDetector.from_checkpoint(checkpoint, device=args.detector_device, dtype=args.detector_dtype,
                                             refiner=args.detector_refiner)
    stage = detector.zoom_stage if zoom_only else detector
    if backend != "fast":
        print(f"detector {args.detector}{' (its zoom stage)' if zoom_only else ''}: choosing how it runs "
              f"(--detector-backend {backend}) ...", file=sys.stderr, flush=True)
        stage.accelerate(backend, int8=args.detector_dtype == "auto")
        if zoom_only:  # what the report counts as the detector's preparation
            detector.setup_s = stage.setup_s
    if torch_only_pre_and_post(stage, zoom_only):
        import torch

        torch.set_num_threads(1)
    blank = np.zeros((480, 640, 3), dtype=np.uint8)
    detector.predict(blank, centre=(320.0, 240.0)) if zoom_only else detector.predict(blank)
    print(f"detector: {describe_backend(stage)}{', zoom stage alone about the object' if zoom_only else ''} "
          f"({stage.setup_s:.1f} s to prepare)", file=sys.stderr, flush=True)
    settings = HybridSettings(margin_px=args.margin_px, min_points=args.min_region_points,
                              zoom_on_object=args.zoom_centre == "object")
    search = None if args.region_seeds is None else GraspSearchSettings(n_seeds=args.region_seeds)
    return HybridProposer(detector, settings, search=search)


def torch_only_pre_and_post(stage, zoom_only: bool) -> bool:
    """Whether every stage that runs is on ONNX Runtime on the CPU, so that torch only crops
    and decodes (a few small ops per image): the simulator then keeps torch to one thread.
    With two, torch's idle OpenMP threads kept spinning after the crop on the cores that ONNX
    Runtime's threads then needed: after a look on the 2-core AMD EPYC (2026-12-17, seeds
    7000-7001) the zoom stage's ``predict`` took 38.7 ms (its forward 34.4) with two torch
    threads and 32.0 ms (26.9) with one."""
    stages = [stage] if zoom_only or getattr(stage, "refiner", None) is None else [stage, stage.refiner]
    return all(str(getattr(s, "backend", "")).startswith("onnxruntime")
               and str(getattr(s, "device", "cpu")).startswith("cpu") for s in stages)


def detector_backend(args) -> str:
    """``--detector-backend``, or what the older ``--[no-]detector-compile`` asks for."""
    if args.detector_compile is None:
        return args.detector_backend
    wanted = "compile" if args.detector_compile else "fast"
    if args.detector_backend not in ("auto", wanted):
        flag = "--detector-compile" if args.detector_compile else "--no-detector-compile"
        raise ValueError(f"{flag} contradicts --detector-backend {args.detector_backend}; give one of them")
    return wanted


def describe_backend(detector) -> str:
    """``"onnxruntime fp32 (measured: fast 61.2 ms, onnxruntime 43.1 ms)"``: what runs, and
    what ``accelerate("auto")`` measured (each stage, with a refiner)."""
    parts = []
    for name, d in (("", detector), ("refiner ", getattr(detector, "refiner", None))):
        if d is None:
            continue
        text = f"{name}{d.backend} {d.dtype}"
        if d.backend_ms:
            text += " (measured: " + ", ".join(f"{k} {v:.1f} ms" if isinstance(v, float) else f"{k} {v}"
                                               for k, v in d.backend_ms.items()) + ")"
        parts.append(text)
    return "; ".join(parts)


def _layout_key(scenario) -> str:
    d = scenario.to_dict()
    d.pop("object")
    d.pop("seed")
    return json.dumps(d, sort_keys=True)


def _print_episode(rec: dict) -> None:
    outcome = "SUCCESS" if rec["success"] else "FAILURE"
    print(f"{rec['object']} seed {rec['seed']} ({rec['method']}): {outcome}"
          + (f": {rec['reason']}" if rec["reason"] else f": object resting in {rec['target_bin']}"))
    print(f"  detector {rec['t_detector_s']:.3f} s | perception {rec['t_perception_s']:.3f} s "
          f"(render {rec['t_render_s']:.3f}, cloud {rec['t_cloud_s']:.3f}) | grasp search {rec['t_grasp_search_s']:.3f} s | "
          f"motion planning {rec['t_planning_s']:.3f} s | start to plan {rec['t_start_to_plan_s']:.3f} s")
    print(f"  {rec['n_points_processed']} depth pixels lifted, {rec['n_cloud_points']} cloud points, "
          f"{rec['n_grasp_candidates']} candidates ({rec['n_feasible_grasps']} feasible)"
          + (f", {rec['n_region_fallbacks']} fallback(s) to the whole bin" if rec.get("n_region_fallbacks") else ""))
    for tip in rec.get("tips", []):
        print(f"  {tip['move']}" + ("" if tip["planned"] else f": not planned ({tip['reason']})"))
    print(f"  execution: {rec['sim_time_s']:.2f} s simulated in {rec['t_execution_wall_s']:.2f} s wall; "
          f"episode wall {rec['t_wall_s']:.2f} s")


def _print_summary(summary: dict) -> None:
    print(f"success rate {summary['success_rate']:.3f} over {summary['n_episodes']} episodes")
    for name, s in summary["per_object"].items():
        print(f"  {name:22s} {s['success_rate']:.2f} ({s['n']} episodes)")
    for key, s in summary["times"].items():
        print(f"  {key:32s} mean {s['mean']:.3f}  median {s['median']:.3f}  p95 {s['p95']:.3f}  max {s['max']:.3f}")


def _plot_summary(path: Path, summary: dict, records: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from fvitgrasp.atomic import write_figure_atomic

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
    names = list(summary["per_object"])
    a.bar(range(len(names)), [summary["per_object"][n]["success_rate"] for n in names], color="tab:green")
    a.set_xticks(range(len(names)), [n.split("_", 1)[1] for n in names], rotation=30, ha="right")
    a.set_ylim(0, 1.05)
    a.set_ylabel("success rate")
    a.set_title(f"success {summary['success_rate']:.2f} over {summary['n_episodes']} episodes")
    keys = ["t_perception_s", "t_detector_s", "t_grasp_search_s", "t_planning_s", "t_start_to_plan_s"]
    b.boxplot([[r.get(k) or 0.0 for r in records] for k in keys], tick_labels=[k[2:-2] for k in keys])
    b.set_ylabel("wall time (s)")
    b.set_title("wall times per episode")
    fig.tight_layout()
    write_figure_atomic(path, fig)
    plt.close(fig)
