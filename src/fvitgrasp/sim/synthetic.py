"""A synthetic grasp dataset rendered by the station, written in the Cornell layout.

Each scene is one object dropped (seeded) into the first bin, at rest, seen by that bin's
camera (the same 640x480 RGB-D camera the episodes use). Its labels come from geometry, not
from a person: the antipodal grasp search of :mod:`fvitgrasp.sim.grasping` runs on the
rendered cloud exactly as in an episode, and the jaws of the best feasible grasps are
projected into the image with the pinhole model (:func:`fvitgrasp.geometry.camera.project`).

Files per scene ``pcdXXXX`` (what :class:`fvitgrasp.data.CornellDataset` reads unchanged):

- ``pcdXXXXr.png``: RGB, 640x480 uint8;
- ``pcdXXXXd.tiff``: float32 z-depth in metres (Drake's ``inf`` for "too far" kept as is);
- ``pcdXXXXcpos.txt``: the distinct feasible grasps (near-duplicates in centre and angle
  dropped, at most ``max_positives``), best first, 4 lines ``x y`` per rectangle;
- ``pcdXXXXcneg.txt``: a few rejected candidates (collide with the bins, approach from
  below, or hold one visible face only); may be empty;
- ``pcdXXXXmask.png``: the object's pixels (255), those whose depth lifts into the bin's
  interior: what ``fvitgrasp evaluate`` uses for "centre on the object".

The manifest also says whether the scene is ``graspable`` at all
(:func:`fvitgrasp.geometry.graspability.assess_graspability`: a cracker box lying flat is
wider than the gripper opens, and an episode ends such a scene before any detector runs).
The default label search (``"episode"``, :data:`LABEL_SEARCHES`) writes no such scene; the
shipped data's (``"v1"``) labelled pinches along its edges there, so ``evaluate`` reports its
metrics over the graspable scenes as well.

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
``seed_offset + i // len(objects)``; everything random in it (drop, camera jitter, look,
grasp sampling) derives from that seed and ``i``, so workers and shards write the same
files as one process. The default ``seed_offset`` (1000) keeps the synthetic drops apart
from the seeds the simulated trials are measured on.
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
from fvitgrasp.geometry.graspability import assess_graspability
from fvitgrasp.geometry.gripper import WSG_50, GripperSpec
from fvitgrasp.sim.grasping import GraspSearchSettings
from fvitgrasp.sim.scenario import Scenario

__all__ = ["SyntheticConfig", "jaw_corners_W", "grasp_rect_corners", "generate_dataset", "render_scene"]

MANIFEST = "manifest.json"


@dataclass
class SyntheticConfig:
    """What to render and how to label it.

    ``objects``: YCB names cycled over the scenes (default all six); ``seed_offset``: drop
    seed of the first round of objects; ``drop``: the drop distribution (``"whole-bin"``:
    anywhere on the bin floor, against walls and in corners; ``"centre"``: the first
    release's +-6 cm, see :class:`~fvitgrasp.sim.scenario.DropSpec`).

    Labels: ``max_positives`` caps the positives per scene; they are the feasible grasps in
    the search's ranking order with near-duplicates dropped (a grasp whose rectangle centre
    is within ``dedup_px`` pixels *and* whose angle is within ``dedup_deg`` of one already
    kept), so an object seen from above gets the range of angles a person would label.
    ``label_grasps``: how many of the sampler's antipodal candidates (best scored first) are
    checked against the bins and labelled; the distinct feasible ones among them are the
    positives. ``label_search``: which checks make a candidate feasible (a key of
    :data:`LABEL_SEARCHES`: ``"v1"``, those the shipped data was made with; ``"episode"``, the
    filters the episodes' own search applies as well). ``n_negatives``: rejected candidates
    per scene; ``jaw_margin`` (m): free opening drawn beside the object on each side.

    Domain randomisation (each drawn per scene from the scene's seed; 0 switches it off):
    ``camera_jitter`` (m): uniform +- displacement of the camera position (the look-at
    target moves by half of it); ``n_looks``: number of lighting / floor-colour set-ups
    the scenes draw from (light direction within 50 degrees of vertical, intensity 0.6-1.4,
    floor colour), each a fixed function of its index so every worker renders the same.
    """

    objects: tuple[str, ...] = ()
    seed_offset: int = 1000
    drop: str = "whole-bin"
    max_positives: int = 24
    label_grasps: int = 400
    label_search: str = "episode"
    dedup_px: float = 8.0
    dedup_deg: float = 15.0
    n_negatives: int = 3
    jaw_margin: float = 0.01
    camera_jitter: float = 0.0
    n_looks: int = 0
    base_scenario: Scenario | None = None

    def __post_init__(self) -> None:
        from fvitgrasp.sim.scenario import DROP_DISTRIBUTIONS

        checks = [
            (self.drop in DROP_DISTRIBUTIONS, f"drop must be one of {DROP_DISTRIBUTIONS}, found {self.drop!r}"),
            (self.max_positives >= 1, f"max_positives must be >= 1, found {self.max_positives}"),
            (self.label_grasps >= 1, f"label_grasps must be >= 1, found {self.label_grasps}"),
            (self.label_search in LABEL_SEARCHES,
             f"label_search must be one of {sorted(LABEL_SEARCHES)}, found {self.label_search!r}"),
            (self.dedup_px >= 0, f"dedup_px must be >= 0, found {self.dedup_px}"),
            (self.dedup_deg >= 0, f"dedup_deg must be >= 0, found {self.dedup_deg}"),
            (self.n_negatives >= 0, f"n_negatives must be >= 0, found {self.n_negatives}"),
            (self.jaw_margin >= 0, f"jaw_margin must be >= 0 m, found {self.jaw_margin}"),
            (self.camera_jitter >= 0, f"camera_jitter must be >= 0 m, found {self.camera_jitter}"),
            (self.n_looks >= 0, f"n_looks must be >= 0, found {self.n_looks}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def record(self, objects: list[str]) -> dict:
        """The settings that change the files, as stored in (and checked against) the manifest."""
        rec = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "base_scenario"}
        rec["objects"] = list(objects)
        rec["base_scenario"] = None if self.base_scenario is None else self.base_scenario.to_dict()
        return json.loads(json.dumps(rec))


@dataclass(frozen=True)
class SceneLook:
    """One lighting / colour set-up: a directional light in world and the floor's colour."""

    light_direction: tuple[float, float, float]
    light_intensity: float
    floor_rgba: tuple[float, float, float, float]

    def render_params(self):
        from pydrake.geometry import LightParameter, RenderEngineVtkParams

        light = LightParameter(type="directional", frame="world", intensity=self.light_intensity,
                               direction=np.asarray(self.light_direction))
        # a weak headlight keeps faces turned away from the main light from going black
        fill = LightParameter(type="directional", frame="camera", intensity=0.3)
        return RenderEngineVtkParams(lights=[light, fill])


def scene_look(index: int) -> SceneLook:
    """Look number ``index``: a fixed function of the index (not of a worker or a run)."""
    rng = np.random.default_rng([7919, int(index)])
    tilt, azimuth = np.deg2rad(rng.uniform(0, 50)), rng.uniform(0, 2 * np.pi)
    direction = (np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), -np.cos(tilt))
    grey = rng.uniform(0.25, 0.8)
    tint = rng.uniform(-0.1, 0.1, 3)
    rgba = tuple(float(np.clip(grey + t, 0, 1)) for t in tint) + (1.0,)
    return SceneLook(tuple(float(d) for d in direction), float(rng.uniform(0.6, 1.4)), rgba)


@dataclass
class SceneLabels:
    """One rendered scene: images, camera, rectangles (corners in pixels) and bookkeeping."""

    rgb: np.ndarray
    depth: np.ndarray
    positives: np.ndarray          # (P, 4, 2)
    negatives: np.ndarray          # (Q, 4, 2)
    X_WO: np.ndarray
    info: dict = field(default_factory=dict)
    mask: np.ndarray | None = None  # (H, W) bool, the object's pixels


#: what a manifest written before a setting existed had, so that such a folder resumes
RECORD_DEFAULTS_BEFORE = {"label_grasps": 100, "label_search": "v1"}

#: The grasp search the labels come from: every feasible candidate is checked, with the
#: settings the shipped ``drake-bin`` data was generated with (fixed seed count, no
#: upward-face seeds, 3 mm clearance, no depth or axis terms, no pad-overlap filter, bin walls
#: between the jaws not checked, the lever arm taken about the cloud's mean, fingers landing on
#: the object not checked), so the documented commands remake that data draw for draw
#: while the episodes' search moves on.
LABEL_SEARCH = GraspSearchSettings(max_feasible=None, seeds_per_point=None, n_top_seeds=0, clearance=0.003,
                                   depth_weight=0.0, axis_weight=0.0, top_face_axis_weight=0.0, min_pad_overlap=-np.inf, jaws_clear=False,
                                   near_wall_weight=0.0, landing_depth=0.0)


@dataclass(frozen=True)
class LabelSearch:
    """How a scene's positives are found: the grasp search's settings, and whether a scene
    that an episode ends as ``ungraspable`` before any search (a flat cracker box: every
    horizontal width wider than the gripper opens) is labelled at all."""

    settings: GraspSearchSettings
    label_ungraspable: bool


#: The label searches by name (``SyntheticConfig.label_search``).
#:
#: ``"v1"``: the shipped ``drake-bin`` data. It labelled flat cracker boxes with the pinches
#: the search finds on their edges and corners, grasps no episode attempts.
#:
#: ``"episode"`` keeps v1's fixed seed count and ranking (every feasible candidate is a label,
#: so the ranking only decides which ``label_grasps`` are checked) and adds what an episode's
#: search drops candidates for: closer than 6 mm to the bins; less than 5 mm of pad below the
#: object's top (pads that close above a flat top catch nothing); a bin wall between the open
#: jaws. It adds the upward-face seeds' straight-down approaches, and writes no scene that an
#: episode would end as ungraspable (the manifest records it as skipped, with its extents).
LABEL_SEARCHES = {
    "v1": LabelSearch(LABEL_SEARCH, label_ungraspable=True),
    "episode": LabelSearch(dataclasses.replace(LABEL_SEARCH, n_top_seeds=GraspSearchSettings.n_top_seeds,
                                               clearance=GraspSearchSettings.clearance,
                                               min_pad_overlap=GraspSearchSettings.min_pad_overlap,
                                               jaws_clear=True),
                           label_ungraspable=False),
}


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


def distinct_positives(corners: np.ndarray, dedup_px: float, dedup_deg: float, cap: int) -> np.ndarray:
    """Indices (best first) of the rectangles kept: greedy over ``corners`` (K, 4, 2, in
    ranking order), dropping one whose centre is within ``dedup_px`` *and* whose angle
    (mod 180 degrees) is within ``dedup_deg`` of a kept one; at most ``cap``."""
    from fvitgrasp.geometry.rects import GraspRects

    if len(corners) == 0:
        return np.zeros(0, dtype=int)
    r = GraspRects.from_corners(corners).array
    kept: list[int] = []
    for k in range(len(r)):
        if kept:
            d = np.linalg.norm(r[kept, :2] - r[k, :2], axis=1)
            dth = np.abs((r[kept, 2] - r[k, 2] + np.pi / 2) % np.pi - np.pi / 2)
            if np.any((d <= dedup_px) & (dth <= np.deg2rad(dedup_deg))):
                continue
        kept.append(k)
        if len(kept) == cap:
            break
    return np.asarray(kept, dtype=int)


def object_mask(obs) -> np.ndarray:
    """(H, W) bool: the pixels whose depth lifts into the bin's cropped interior, i.e. the
    object (the only thing in the bin) as the perception crop sees it."""
    H, W = obs.view.depth.shape
    mask = np.zeros(H * W, dtype=bool)
    mask[obs.pixels_in_crop] = True
    return mask.reshape(H, W)


def render_scene(scenario: Scenario, checker, config: SyntheticConfig,
                 rng: np.random.Generator, diagrams: dict | None = None,
                 look: SceneLook | None = None) -> SceneLabels:
    """Drop the object (seeded by ``scenario.seed``), render the source bin's camera, search
    grasps on its cloud and project the distinct feasible / some rejected ones into the image.

    ``diagrams`` (optional, {key: (diagram, handles, sensors, context)}) caches the scene
    diagram and one context of it per object and look; the object's pose and the cameras'
    (which may be jittered) are set in that context each time. The context is kept because
    its render engine is its own copy, made cold: a fresh context per scene paid a cold
    render every scene (~0.4 s of a worker's ~1.5 s on a 2-core AMD EPYC), for the same
    images.
    """
    from fvitgrasp.sim import perception
    from fvitgrasp.sim.grasping import search_grasps
    from fvitgrasp.sim.station import build_scene_diagram, rigid_transform, settle_object

    X_WO = settle_object(scenario)
    key = json.dumps([scenario.object, None if look is None else dataclasses.asdict(look)], sort_keys=True)
    if diagrams is not None and key in diagrams:
        diagram, handles, sensors, context = diagrams[key]
    else:
        diagram, handles, sensors = build_scene_diagram(
            scenario, X_WO, with_robot=True, include_picture=False,
            render_params=None if look is None else look.render_params(),
            ground_rgba=None if look is None else look.floor_rgba)
        context = diagram.CreateDefaultContext()
        if diagrams is not None:
            diagrams[key] = (diagram, handles, sensors, context)
    handles.plant.SetFreeBodyPose(handles.plant.GetMyMutableContextFromRoot(context),
                                  handles.object_body, rigid_transform(X_WO))
    for cam in scenario.cameras:  # the scenario's (maybe jittered) camera poses
        sensor = sensors[cam.name]
        sensor.SetX_PB(sensor.GetMyMutableContextFromRoot(context), rigid_transform(cam.X_WC()))
    source = scenario.bins[0].name
    obs = perception.observe_bin(_Scene(diagram, scenario), context, source)
    info = {"object": scenario.object, "seed": scenario.seed, "n_cloud_points": int(len(obs.p_W)),
            "camera": obs.view.camera_name}
    empty = np.zeros((0, 4, 2))
    mask = object_mask(obs)
    if len(obs.p_W) < 30:
        info["skipped"] = f"object not seen ({len(obs.p_W)} points)"
        return SceneLabels(obs.view.rgb, obs.view.depth, empty, empty, X_WO, info, mask)
    labeller = LABEL_SEARCHES[config.label_search]
    verdict = assess_graspability(obs.p_W, WSG_50.pad_gap(), scenario.bins[0].floor_z_W())
    # an episode ends such a scene as "ungraspable" before any detector looks at it
    info["graspable"] = bool(verdict.graspable)
    if not verdict.graspable and not labeller.label_ungraspable:
        info["skipped"] = verdict.reason
        return SceneLabels(obs.view.rgb, obs.view.depth, empty, empty, X_WO, info, mask)
    # the lever arm about the cloud's mean, as when the shipped data was made (the episodes'
    # search now takes the footprint's middle, a closer stand-in for the centre of mass)
    found = search_grasps(obs.p_W, obs.n_W, scenario, source, rng, checker,
                          settings=dataclasses.replace(labeller.settings, max_grasps=config.label_grasps),
                          object_centre_W=obs.p_W.mean(axis=0))
    g = found.grasps
    pos_idx = found.order
    neg_idx = np.flatnonzero(~found.feasible)[: config.n_negatives] if len(g) else np.zeros(0, int)
    pos = grasp_rect_corners(g.X_WG[pos_idx], g.width[pos_idx], obs.view.intrinsics, obs.view.X_WC,
                             jaw_margin=config.jaw_margin) if len(pos_idx) else empty
    neg = grasp_rect_corners(g.X_WG[neg_idx], g.width[neg_idx], obs.view.intrinsics, obs.view.X_WC,
                             jaw_margin=config.jaw_margin) if len(neg_idx) else empty
    # a rectangle must be finite and inside the image to be a usable label
    H, W = obs.view.rgb.shape[:2]

    def _ok(c: np.ndarray) -> np.ndarray:
        return np.isfinite(c).all(axis=(1, 2)) & (c[..., 0] >= 0).all(1) & (c[..., 0] <= W - 1).all(1) \
            & (c[..., 1] >= 0).all(1) & (c[..., 1] <= H - 1).all(1)

    pos, neg = pos[_ok(pos)], neg[_ok(neg)]
    pos = pos[distinct_positives(pos, config.dedup_px, config.dedup_deg, config.max_positives)]
    info.update(n_candidates=int(len(g)), n_feasible=int(found.feasible.sum()),
                n_positives=int(len(pos)), n_negatives=int(len(neg)))
    if len(pos) == 0:
        info["skipped"] = found.reason or "no feasible grasp projects inside the image"
    return SceneLabels(obs.view.rgb, obs.view.depth, pos, neg, X_WO, info, mask)


def _write_rects(path: Path, corners: np.ndarray) -> None:
    lines = [f"{x:.2f} {y:.2f}" for x, y in np.asarray(corners).reshape(-1, 2)]
    with atomic_output(path) as tmp:
        tmp.write_text("\n".join(lines) + ("\n" if lines else ""))


# zlib level 1, not Pillow's default 6: the same pixels in ~30 % larger files, encoded in
# ~25 ms instead of ~63 ms for a 640x480 colour image (a scene is ~0.7 s of a worker's time)
PNG_COMPRESS_LEVEL = 1


def _write_scene(out: Path, stem: str, labels: SceneLabels) -> None:
    import tifffile
    from PIL import Image

    with atomic_output(out / f"{stem}d.tiff") as tmp:
        tifffile.imwrite(tmp, np.asarray(labels.depth, dtype=np.float32))
    if labels.mask is not None:
        with atomic_output(out / f"{stem}mask.png") as tmp:
            Image.fromarray(np.asarray(labels.mask, dtype=np.uint8) * 255).save(
                tmp, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    _write_rects(out / f"{stem}cneg.txt", labels.negatives)
    _write_rects(out / f"{stem}cpos.txt", labels.positives)
    with atomic_output(out / f"{stem}r.png") as tmp:  # last: its presence marks a complete scene
        Image.fromarray(np.ascontiguousarray(labels.rgb)).save(tmp, format="PNG", compress_level=PNG_COMPRESS_LEVEL)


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


def parse_shard(spec: str | None) -> tuple[int, int]:
    """``"i/K"`` -> (i, K): shard i (0-based) of K. ``None`` -> (0, 1), everything."""
    if spec is None:
        return 0, 1
    parts = str(spec).split("/")
    try:
        i, k = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"--shard {spec!r}: expected i/K with integers 0 <= i < K, e.g. 0/4") from None
    if not (k >= 1 and 0 <= i < k):
        raise ValueError(f"--shard {spec!r}: expected i/K with 0 <= i < K (shards are numbered from 0), "
                         f"e.g. 0/{max(k, 2)} .. {max(k, 2) - 1}/{max(k, 2)}")
    return i, k


def manifest_name(shard: tuple[int, int] = (0, 1)) -> str:
    """``manifest.json``, or ``manifest.shard-i-of-K.json`` for shard i of K: K shards can
    write into one folder (a cluster's shared file system) without touching each other's
    files; :func:`merge_shards` joins their manifests."""
    i, k = shard
    return MANIFEST if k == 1 else f"manifest.shard-{i}-of-{k}.json"


def scene_plan(config: SyntheticConfig, objects: list[str], index: int) -> tuple[str, int]:
    """(object, drop seed) of scene ``index``: the same whatever the workers or shards."""
    return objects[index % len(objects)], config.seed_offset + index // len(objects)


_WORKER: dict = {}


def _init_worker(config: SyntheticConfig, objects: list[str], out: str) -> None:
    import pydrake.all  # noqa: F401

    from fvitgrasp.sim.episode import _quiet_drake

    _quiet_drake()
    _WORKER.clear()
    _WORKER.update(config=config, objects=objects, out=Path(out), checkers={}, diagrams={})


def _render_index(i: int) -> tuple[str, dict]:
    """Render, label and write scene ``i`` (in a worker or in this process)."""
    from fvitgrasp.sim.grasping import GripperCollisionChecker

    config, objects, out = _WORKER["config"], _WORKER["objects"], _WORKER["out"]
    stem = f"pcd{i:04d}"
    name, seed = scene_plan(config, objects, i)
    base = config.base_scenario
    scenario = Scenario(name, seed) if base is None else dataclasses.replace(base, object=name, seed=seed)
    scenario = dataclasses.replace(scenario, drop=dataclasses.replace(scenario.drop, distribution=config.drop))
    rng = np.random.default_rng([seed, 2, i])
    scenario = _jittered(scenario, config.camera_jitter, rng)
    look = scene_look(int(rng.integers(config.n_looks))) if config.n_looks else None
    if name not in _WORKER["checkers"]:  # the bins do not move; one checker per object's parser
        _WORKER["checkers"][name] = GripperCollisionChecker(scenario)
    t0 = time.perf_counter()
    labels = render_scene(scenario, _WORKER["checkers"][name], config, rng, _WORKER["diagrams"], look)
    labels.info["t_wall_s"] = round(time.perf_counter() - t0, 3)
    if "skipped" not in labels.info:
        _write_scene(out, stem, labels)
    return stem, labels.info


MANIFEST_WRITE_PERIOD_S = 2.0  # the manifest is rewritten at most this often while scenes come in


def _scene_done(out: Path, stem: str, scenes: dict) -> bool:
    """Whether a resumed run can skip scene ``stem``: recorded in the manifest, and either
    skipped there or complete on disk (its ``r.png``, written last, is present)."""
    info = scenes.get(stem)
    return info is not None and bool(info.get("skipped") or (out / f"{stem}r.png").is_file())


def generate_dataset(out_dir: str | Path, n_scenes: int, config: SyntheticConfig | None = None,
                     first_scene: int = 0, progress: bool = True, workers: int = 1,
                     shard: tuple[int, int] = (0, 1)) -> dict:
    """Render scenes ``first_scene .. first_scene + n_scenes - 1`` into ``out_dir``.

    ``workers`` processes render in parallel (each scene's files depend only on its index,
    so any number of workers writes the same files); ``shard=(i, K)`` renders only the
    scenes whose index is ``i`` modulo ``K`` and records them in its own manifest
    (:func:`manifest_name`). Resumes: scenes the manifest records as complete (``r.png``
    present) or skipped are not rendered again (the manifest is written every
    ``MANIFEST_WRITE_PERIOD_S`` and on the way out, also when interrupted); a manifest written with
    other settings is refused, naming them. Returns the manifest (``config``, and
    ``scenes`` {``"pcdXXXX"``: info}).
    """
    import multiprocessing

    from fvitgrasp.sim.models import get_object, object_names

    config = config or SyntheticConfig()
    if n_scenes < 1:
        raise ValueError(f"n_scenes must be >= 1, found {n_scenes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, found {workers}")
    if first_scene < 0 or first_scene + n_scenes > 10000:
        raise ValueError(f"scene indices {first_scene}..{first_scene + n_scenes - 1} do not fit "
                         "the Cornell names pcd0000..pcd9999")
    shard_i, shard_k = shard
    objects = list(config.objects) or object_names()
    for name in objects:
        get_object(name)  # unknown names list the known ones
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / manifest_name(shard)
    manifest = _load_manifest(manifest_path)
    cfg_record = config.record(objects)
    old = manifest.get("config")
    if old is not None:
        old = {**RECORD_DEFAULTS_BEFORE, **old}
        if old != cfg_record:
            changed = sorted(k for k in set(old) | set(cfg_record) if old.get(k) != cfg_record.get(k))
            raise ValueError(f"{manifest_path}: written with other settings ({', '.join(changed)}: "
                             f"{ {k: old.get(k) for k in changed} } there, now "
                             f"{ {k: cfg_record.get(k) for k in changed} }); use another folder or the same "
                             "settings")
    manifest["config"] = cfg_record
    manifest["shard"] = [shard_i, shard_k]
    scenes: dict = manifest.setdefault("scenes", {})

    mine = [i for i in range(first_scene, first_scene + n_scenes) if i % shard_k == shard_i]
    todo = [i for i in mine if not _scene_done(out, f"pcd{i:04d}", scenes)]
    if progress and len(todo) < len(mine):
        print(f"resuming: {len(mine) - len(todo)} of {len(mine)} scenes already in {out}")
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc="scenes", unit="scene", disable=not progress)
    t_start = time.perf_counter()
    n_ok = sum("skipped" not in s for s in scenes.values())
    last_write = t_start

    def record(stem: str, info: dict) -> None:
        nonlocal n_ok, last_write
        before = scenes.get(stem)  # a scene recorded complete whose files were deleted comes again
        scenes[stem] = info
        n_ok += ("skipped" not in info) - (before is not None and "skipped" not in before)
        # Rewriting the whole manifest after every scene grew to ~70 ms of this process's
        # time a scene by the 3600th (a 1 MB file), beside workers that need both cores; a
        # scene written but not yet recorded is rendered again on resume, to the same files.
        if time.perf_counter() - last_write >= MANIFEST_WRITE_PERIOD_S:
            write_json_atomic(manifest_path, manifest)
            last_write = time.perf_counter()
        bar.update(1)
        bar.set_postfix_str(f"{n_ok} written, {len(scenes) - n_ok} skipped")

    try:
        if workers == 1 or len(todo) <= 1:
            _init_worker(config, objects, str(out))
            for i in todo:
                record(*_render_index(i))
        else:
            ctx = multiprocessing.get_context("spawn")  # VTK / EGL do not survive a fork
            with ctx.Pool(workers, initializer=_init_worker, initargs=(config, objects, str(out))) as pool:
                for stem, info in pool.imap_unordered(_render_index, todo):
                    record(stem, info)
    finally:
        bar.close()
        write_json_atomic(manifest_path, manifest)  # every scene done, also when interrupted
    elapsed = time.perf_counter() - t_start
    manifest["last_run"] = {"scenes": len(todo), "workers": workers, "wall_s": round(elapsed, 1),
                            "scenes_per_s": round(len(todo) / elapsed, 3) if elapsed > 0 and todo else None}
    manifest["scenes"] = dict(sorted(scenes.items()))
    write_json_atomic(manifest_path, manifest)
    return manifest


def merge_shards(folder: str | Path) -> dict:
    """Join the shard manifests of ``folder`` (``manifest.shard-i-of-K.json``) into its
    ``manifest.json``. Refuses shards written with different settings, missing shards,
    or a scene listed by two shards. Returns the merged manifest."""
    folder = Path(folder)
    paths = sorted(folder.glob("manifest.shard-*-of-*.json"))
    if not paths:
        raise FileNotFoundError(f"{folder}: no shard manifests (manifest.shard-i-of-K.json) to merge")
    parts = [(p, _load_manifest(p)) for p in paths]
    ks = {tuple(m.get("shard", (None, None)))[1] for _, m in parts}
    if len(ks) != 1:
        raise ValueError(f"{folder}: shard manifests of different shard counts {sorted(map(str, ks))}")
    (k,) = ks
    found = sorted(m["shard"][0] for _, m in parts)
    if found != list(range(k)):
        missing = sorted(set(range(k)) - set(found))
        raise ValueError(f"{folder}: shards {missing} of {k} are missing (found {found})")
    config = parts[0][1].get("config")
    scenes: dict = {}
    for p, m in parts:
        if m.get("config") != config:
            raise ValueError(f"{p}: written with other settings than {paths[0].name}")
        for stem, info in m["scenes"].items():
            if stem in scenes:
                raise ValueError(f"{p}: scene {stem} is also in another shard")
            scenes[stem] = info
    merged = {"config": config, "shard": [0, 1], "merged_from": [p.name for p, _ in parts],
              "scenes": dict(sorted(scenes.items()))}
    write_json_atomic(folder / MANIFEST, merged)
    return merged
