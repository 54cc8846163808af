"""A synthetic grasp dataset rendered by the station, written in the Cornell layout.

Each scene is one object dropped (seeded) into the first bin, at rest, seen by that bin's
camera (the same 640x480 RGB-D camera the episodes use). Its labels come from geometry, not
from a person: the antipodal grasp search of :mod:`fvitgrasp.sim.grasping` runs on the
rendered cloud exactly as in an episode, and the jaws of the best feasible grasps are
projected into the image with the pinhole model (:func:`fvitgrasp.geometry.camera.project`).

Files per scene ``pcdXXXX`` (what :class:`fvitgrasp.data.CornellDataset` reads unchanged):

- ``pcdXXXXr.png``: RGB, 640x480 uint8;
- ``pcdXXXXd.tiff``: float32 z-depth in metres (Drake's ``inf`` for "too far" kept as is);
- ``pcdXXXXcpos.txt``: the top-``K`` feasible grasps, 4 lines ``x y`` per rectangle;
- ``pcdXXXXcneg.txt``: a few rejected candidates (collide with the bins, approach from
  below, or hold one visible face only); may be empty.

A rectangle is the projection of the jaw "footprint" at the grasp: centred between the pads
(the middle of the contact pads along the approach, centred on the object along the
closing axis), its first edge (corner 0 -> 1, Cornell order) along the closing axis ``x_G``
with length ``width`` = the object's extent between the jaws plus ``jaw_margin`` on each
side (capped at the gripper's pad gap), its second edge along ``z_G`` with the fingers'
width (20 mm for the WSG 50). Perspective makes the projection a near-parallelogram;
``GraspRects.from_corners`` averages opposite edges.

A scene without a feasible grasp (e.g. the cracker box lying flat, wider than the gripper
opens) would have no positive, which the Cornell layout does not allow; it is recorded in
the manifest as skipped and no image is written. ``manifest.json`` lists every scene index
with its object, seed and counts; it is rewritten (atomically) after each scene, so a rerun
with the same arguments resumes, skipping scenes already written or skipped. The RGB file
is written last: a scene whose ``r.png`` exists is complete.

Scene ``i`` uses object ``objects[i % len(objects)]`` and drop seed
``seed_offset + i // len(objects)``. The default ``seed_offset`` (1000) keeps the synthetic
drops apart from the seeds 0-9 the simulated trials are measured on.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fvitgrasp.atomic import atomic_output, write_json_atomic
from fvitgrasp.geometry.camera import invert_pose, project, transform_points
from fvitgrasp.geometry.gripper import WSG_50, GripperSpec
from fvitgrasp.sim.scenario import Scenario

__all__ = ["SyntheticConfig", "jaw_corners_W", "grasp_rect_corners", "generate_dataset", "render_scene"]

MANIFEST = "manifest.json"


@dataclass
class SyntheticConfig:
    """What to render and how to label it.

    ``objects``: YCB names cycled over the scenes (default all six); ``seed_offset``: drop
    seed of the first round of objects; ``top_k``: positives per scene (best feasible
    grasps by the search's ranking); ``n_negatives``: rejected candidates per scene;
    ``jaw_margin`` (m): free opening drawn beside the object on each side;
    ``camera_jitter`` (m): uniform +- perturbation of the camera position (the look-at
    target moves by half of it), drawn per scene from the scene's seed; 0 keeps the
    episodes' camera exactly.
    """

    objects: tuple[str, ...] = ()
    seed_offset: int = 1000
    top_k: int = 5
    n_negatives: int = 3
    jaw_margin: float = 0.01
    camera_jitter: float = 0.0
    base_scenario: Scenario | None = None

    def __post_init__(self) -> None:
        if self.top_k < 1:
            raise ValueError(f"top_k must be >= 1, found {self.top_k}")
        if self.n_negatives < 0:
            raise ValueError(f"n_negatives must be >= 0, found {self.n_negatives}")
        if self.jaw_margin < 0:
            raise ValueError(f"jaw_margin must be >= 0 m, found {self.jaw_margin}")
        if self.camera_jitter < 0:
            raise ValueError(f"camera_jitter must be >= 0 m, found {self.camera_jitter}")


@dataclass
class SceneLabels:
    """One rendered scene: images, camera, rectangles (corners in pixels) and bookkeeping."""

    rgb: np.ndarray
    depth: np.ndarray
    positives: np.ndarray          # (P, 4, 2)
    negatives: np.ndarray          # (Q, 4, 2)
    X_WO: np.ndarray
    info: dict = field(default_factory=dict)


def jaw_corners_W(X_WG: np.ndarray, width: np.ndarray, gripper: GripperSpec = WSG_50,
                  jaw_margin: float = 0.01) -> np.ndarray:
    """World corners (K, 4, 3) of each grasp's jaw rectangle, in the Cornell order.

    Centre: the middle of the contact pads along the approach ``y_G`` (``x_G = z_G = 0``,
    where the search centres the object). Corner 0 -> 1 runs along the closing axis ``x_G``
    over ``width + 2 jaw_margin`` (capped at the pad gap of the fully open gripper), 1 -> 2
    along ``z_G`` over the fingers' width.
    """
    X_WG = np.asarray(X_WG, dtype=float).reshape(-1, 4, 4)
    width = np.broadcast_to(np.asarray(width, dtype=float), (len(X_WG),))
    y_pad = gripper.finger_tip_y - gripper.contact_length / 2
    c = X_WG[:, :3, 3] + y_pad * X_WG[:, :3, 1]
    half_w = np.minimum(width + 2 * jaw_margin, gripper.pad_gap()) / 2
    half_h = gripper.finger_size[2] / 2
    x, z = X_WG[:, :3, 0], X_WG[:, :3, 2]
    u, v = half_w[:, None] * x, half_h * z
    return np.stack([c - u - v, c + u - v, c + u + v, c - u + v], axis=1)


def grasp_rect_corners(X_WG: np.ndarray, width: np.ndarray, intrinsics, X_WC: np.ndarray,
                       gripper: GripperSpec = WSG_50, jaw_margin: float = 0.01) -> np.ndarray:
    """Pixel corners (K, 4, 2) of the grasps' jaw rectangles seen by camera C (pinhole)."""
    corners_W = jaw_corners_W(X_WG, width, gripper, jaw_margin)
    if len(corners_W) == 0:
        return np.zeros((0, 4, 2))
    p_C = transform_points(invert_pose(X_WC), corners_W.reshape(-1, 3))
    return project(p_C, intrinsics).reshape(-1, 4, 2)


def _jittered(scenario: Scenario, jitter: float, rng: np.random.Generator) -> Scenario:
    if jitter <= 0:
        return scenario
    cams = []
    for cam in scenario.cameras:
        pos = np.asarray(cam.position, float) + rng.uniform(-jitter, jitter, 3)
        tgt = np.asarray(cam.target, float) + rng.uniform(-jitter / 2, jitter / 2, 3)
        cams.append(dataclasses.replace(cam, position=pos.tolist(), target=tgt.tolist()))
    return dataclasses.replace(scenario, cameras=cams)


@dataclass
class _Scene:
    """What :func:`fvitgrasp.sim.perception.observe_bin` needs: a diagram and its scenario."""

    diagram: object
    scenario: Scenario


def render_scene(scenario: Scenario, checker, config: SyntheticConfig,
                 rng: np.random.Generator, diagrams: dict | None = None) -> SceneLabels:
    """Drop the object (seeded by ``scenario.seed``), render the source bin's camera, search
    grasps on its cloud and project the best feasible / some rejected ones into the image.

    ``diagrams`` (optional, {key: (diagram, handles)}) caches the scene diagram per object
    and camera layout; the object's pose is set in a fresh context each time.
    """
    from fvitgrasp.sim import perception
    from fvitgrasp.sim.grasping import search_grasps
    from fvitgrasp.sim.station import build_scene_diagram, rigid_transform, settle_object

    X_WO = settle_object(scenario)
    key = json.dumps([scenario.object, [dataclasses.asdict(c) for c in scenario.cameras]], sort_keys=True)
    if diagrams is not None and key in diagrams:
        diagram, handles = diagrams[key]
    else:
        diagram, handles, _ = build_scene_diagram(scenario, X_WO, with_robot=True, include_picture=False)
        if diagrams is not None:
            diagrams[key] = (diagram, handles)
    context = diagram.CreateDefaultContext()
    handles.plant.SetFreeBodyPose(handles.plant.GetMyMutableContextFromRoot(context),
                                  handles.object_body, rigid_transform(X_WO))
    source = scenario.bins[0].name
    obs = perception.observe_bin(_Scene(diagram, scenario), context, source)
    info = {"object": scenario.object, "seed": scenario.seed, "n_cloud_points": int(len(obs.p_W)),
            "camera": obs.camera_name}
    empty = np.zeros((0, 4, 2))
    if len(obs.p_W) < 30:
        info["skipped"] = f"object not seen ({len(obs.p_W)} points)"
        return SceneLabels(obs.rgb, obs.depth, empty, empty, X_WO, info)
    found = search_grasps(obs.p_W, obs.n_W, scenario, source, rng, checker)
    g = found.grasps
    pos_idx = found.order[: config.top_k]
    neg_idx = np.flatnonzero(~found.feasible)[: config.n_negatives] if len(g) else np.zeros(0, int)
    pos = grasp_rect_corners(g.X_WG[pos_idx], g.width[pos_idx], obs.intrinsics, obs.X_WC,
                             jaw_margin=config.jaw_margin) if len(pos_idx) else empty
    neg = grasp_rect_corners(g.X_WG[neg_idx], g.width[neg_idx], obs.intrinsics, obs.X_WC,
                             jaw_margin=config.jaw_margin) if len(neg_idx) else empty
    # a rectangle must be finite and inside the image to be a usable label
    H, W = obs.rgb.shape[:2]

    def _ok(c: np.ndarray) -> np.ndarray:
        return np.isfinite(c).all(axis=(1, 2)) & (c[..., 0] >= 0).all(1) & (c[..., 0] <= W - 1).all(1) \
            & (c[..., 1] >= 0).all(1) & (c[..., 1] <= H - 1).all(1)

    pos, neg = pos[_ok(pos)], neg[_ok(neg)]
    info.update(n_candidates=int(len(g)), n_feasible=int(found.feasible.sum()),
                n_positives=int(len(pos)), n_negatives=int(len(neg)))
    if len(pos) == 0:
        info["skipped"] = found.reason or "no feasible grasp projects inside the image"
    return SceneLabels(obs.rgb, obs.depth, pos, neg, X_WO, info)


def _write_rects(path: Path, corners: np.ndarray) -> None:
    lines = [f"{x:.2f} {y:.2f}" for x, y in np.asarray(corners).reshape(-1, 2)]
    with atomic_output(path) as tmp:
        tmp.write_text("\n".join(lines) + ("\n" if lines else ""))


def _write_scene(out: Path, stem: str, labels: SceneLabels) -> None:
    import tifffile
    from PIL import Image

    with atomic_output(out / f"{stem}d.tiff") as tmp:
        tifffile.imwrite(tmp, np.asarray(labels.depth, dtype=np.float32))
    _write_rects(out / f"{stem}cneg.txt", labels.negatives)
    _write_rects(out / f"{stem}cpos.txt", labels.positives)
    with atomic_output(out / f"{stem}r.png") as tmp:  # last: its presence marks a complete scene
        Image.fromarray(np.ascontiguousarray(labels.rgb)).save(tmp, format="PNG")


def _load_manifest(path: Path) -> dict:
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc}); move it away to start afresh") from None
    if not isinstance(data, dict) or not isinstance(data.get("scenes"), dict):
        raise ValueError(f"{path}: expected an object with a 'scenes' mapping, found {type(data).__name__}")
    return data


def generate_dataset(out_dir: str | Path, n_scenes: int, config: SyntheticConfig | None = None,
                     first_scene: int = 0, progress: bool = True) -> dict:
    """Render scenes ``first_scene .. first_scene + n_scenes - 1`` into ``out_dir``.

    Resumes: scenes already complete (``r.png`` present) or recorded as skipped in the
    manifest are not rendered again. Returns the manifest (also written as
    ``out_dir/manifest.json``): ``config``, and ``scenes`` {``"pcdXXXX"``: info}.
    """
    import pydrake.all  # noqa: F401  (before _quiet_drake: importing pydrake resets its logger)

    from fvitgrasp.sim.episode import _quiet_drake
    from fvitgrasp.sim.grasping import GripperCollisionChecker
    from fvitgrasp.sim.models import get_object, object_names

    config = config or SyntheticConfig()
    if n_scenes < 1:
        raise ValueError(f"n_scenes must be >= 1, found {n_scenes}")
    if first_scene < 0 or first_scene + n_scenes > 10000:
        raise ValueError(f"scene indices {first_scene}..{first_scene + n_scenes - 1} do not fit "
                         "the Cornell names pcd0000..pcd9999")
    objects = list(config.objects) or object_names()
    for name in objects:
        get_object(name)  # unknown names list the known ones
    _quiet_drake()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / MANIFEST
    manifest = _load_manifest(manifest_path)
    cfg_record = {"objects": objects, "seed_offset": config.seed_offset, "top_k": config.top_k,
                  "n_negatives": config.n_negatives, "jaw_margin": config.jaw_margin,
                  "camera_jitter": config.camera_jitter}
    if manifest.get("config") not in (None, cfg_record):
        raise ValueError(f"{manifest_path}: written with different settings {manifest['config']}; "
                         f"now {cfg_record}; use another folder or the same settings")
    manifest["config"] = cfg_record
    scenes: dict = manifest.setdefault("scenes", {})

    todo = []
    for i in range(first_scene, first_scene + n_scenes):
        stem = f"pcd{i:04d}"
        if (out / f"{stem}r.png").is_file() or scenes.get(stem, {}).get("skipped"):
            continue
        todo.append(i)
    if progress and len(todo) < n_scenes:
        print(f"resuming: {n_scenes - len(todo)} of {n_scenes} scenes already in {out}")

    base = config.base_scenario
    checkers: dict = {}
    diagrams: dict = {}
    from tqdm import tqdm

    bar = tqdm(todo, desc="scenes", unit="scene", disable=not progress)
    for i in bar:
        stem = f"pcd{i:04d}"
        name, seed = objects[i % len(objects)], config.seed_offset + i // len(objects)
        if base is None:
            scenario = Scenario(name, seed)
        else:
            scenario = dataclasses.replace(base, object=name, seed=seed)
        rng = np.random.default_rng([seed, 2, i])
        scenario = _jittered(scenario, config.camera_jitter, rng)
        if name not in checkers:  # the bins do not move; one checker per object's parser
            checkers[name] = GripperCollisionChecker(scenario)
        t0 = time.perf_counter()
        labels = render_scene(scenario, checkers[name], config, rng,
                              diagrams if config.camera_jitter == 0 else None)
        labels.info["t_wall_s"] = round(time.perf_counter() - t0, 3)
        if "skipped" not in labels.info:
            _write_scene(out, stem, labels)
        scenes[stem] = labels.info
        write_json_atomic(manifest_path, manifest)
        n_ok = sum("skipped" not in s for s in scenes.values())
        bar.set_postfix_str(f"{n_ok} written, {len(scenes) - n_ok} skipped")
    write_json_atomic(manifest_path, manifest)
    return manifest
