"""Antipodal grasp candidates for a parallel-jaw gripper, sampled and scored on a point cloud.

The search follows the antipodal sampler of the MIT manipulation course, vectorised so that
all candidates are checked at once:

1. **Sample** seed points of the cloud (``rng`` passed in). For each seed with outward
   normal ``n``, the closing axis is ``x_G = -n`` (pointing into the object). The approach
   axis ``y_G`` starts as the direction closest to straight down (``-z_W``) that is
   perpendicular to ``x_G`` and is rolled about ``x_G`` by ``n_rotations`` angles in
   ``[-max_roll, max_roll]``; for each of a few ``depths`` (how far the finger tips reach
   past the seed along ``y_G``) the gripper frame G is placed so that the seed lies on the
   inner face of the left (``-x_G``) finger, fully open, in the fingers' mid-plane.
2. **Centre** each candidate along ``x_G`` so that the cloud points between the jaws (the
   gripper's closing region) lie in the middle: when the jaws close they meet the object at
   the same time.
3. **Reject** a candidate when a cloud point lies inside a finger (fully open) or the palm,
   optionally swept back along ``-y_G`` by ``approach_distance`` (the last stretch of the
   approach); when one of those boxes, or the closing region between the open jaws (they
   would squeeze a bin wall with the object, one finger inside the bin and one outside),
   overlaps a world obstacle box (bin floor, walls:
   exact separating-axis test, checked first because it is cheap); when the pads' contact
   region (the last stretch of the fingers) holds fewer than ``min_contact_points`` points;
   when the object between the jaws is thinner than the closed pads (or ``min_width``); or,
   with ``min_top_down``, when it approaches too far from straight down.
4. **Score** ``antipodality + top_down_weight * top_down - offcentre_weight * offcentre``.
   *antipodality* is the mean over the two jaws of the mean over that jaw's contact points
   of ``w_i * clip((c_i - cos a) / (1 - cos a), 0, 1)``: ``c_i`` is the cosine between the
   point's outward normal and the direction the jaw pushes from (``-x_G`` at the left jaw,
   ``+x_G`` at the right), so a normal along the axis counts 1 and one at
   ``a = max_contact_angle_deg`` (default 30, inside a friction cone of mu = 0.58) or more
   counts 0. A jaw's contact points are the points in front of its pad within
   ``contact_band`` of the object's extreme along ``x_G`` in the closing region (where the
   closing jaw stops). Normals oriented towards the camera point out of the material, so
   the sign matters: a single visible face seen by both jaws' bands scores for one jaw
   only. Results: 1 when both jaws press on faces perpendicular to the closing axis; at
   most 0.5 when the far jaw's surface is unseen (one camera); 0 for a closing axis 45
   degrees across a box's edge or corner. PCA normals *on* an edge bisect its faces and
   would look antipodal to such an axis; when the caller passes each point's surface
   variation (``pointcloud.estimate_normals_and_curvature``) the weight ``w_i`` (1 below
   ``max_curvature / 2``, linearly down to 0 at ``max_curvature``) discounts them, and
   seeds are drawn only where ``w_i > 0``; without it every ``w_i = 1``.
   *top_down* ``= y_G . (-z_W)`` prefers approaching from above; *offcentre* is the
   contact points' mean |z_G| offset from the fingers' mid-plane relative to half the
   finger width.

The cloud and its normals must be in the world frame W (``z_W`` up). Gripper dimensions come
from a :class:`~fvitgrasp.geometry.gripper.GripperSpec`; G is its frame (see that module).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fvitgrasp.geometry.gripper import GripperSpec

__all__ = [
    "AntipodalGrasps",
    "GraspEvaluation",
    "REJECT_REASONS",
    "antipodal_candidate_frames",
    "evaluate_grasps",
    "sample_antipodal_grasps",
]

#: Why a candidate was rejected, in the order the checks are reported (first failing wins).
REJECT_REASONS = (
    "approach_direction",
    "empty_closing_region",
    "obstacle_collision",
    "cloud_collision",
    "too_few_contacts",
    "too_thin",
)


@dataclass
class GraspEvaluation:
    """Per-candidate results of :func:`evaluate_grasps`, all arrays of length C.

    ``X_WG`` are the (re-centred) candidate poses, ``valid`` says which passed every check,
    ``reason`` names the first failed check (``""`` when valid, else one of
    ``REJECT_REASONS``); ``score`` is ``-inf`` for rejected candidates. ``width`` is the
    object's extent along ``x_G`` between the jaws (closing region, m), ``n_contact`` the
    number of cloud points in front of the pads (contact region). The contact terms (``antipodality``, ``offcentre``, ``width``,
    ``n_contact``) are computed only for candidates that pass the emptiness and collision
    checks and are 0 for the others.
    """

    X_WG: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    score: np.ndarray
    antipodality: np.ndarray
    top_down: np.ndarray
    offcentre: np.ndarray
    width: np.ndarray
    n_contact: np.ndarray

    def __len__(self) -> int:
        return len(self.valid)

    def rejection_counts(self) -> dict[str, int]:
        """How many candidates each check rejected."""
        return {r: int(np.count_nonzero(self.reason == r)) for r in REJECT_REASONS}


@dataclass
class AntipodalGrasps:
    """The best K grasps, best first. ``X_WG`` (K, 4, 4) poses of the gripper frame G in W
    (centred on the object along the closing axis), ``score`` (K,) and its terms
    ``antipodality``, ``top_down``, ``offcentre`` (see the module docstring), ``width`` (K,)
    the object's extent along ``x_G`` between the jaws (m; ``gripper.opening_for_width(width)``
    is the joint width at which the pads touch it), ``n_contact`` points in front of the
    pads, and where each came
    from: ``seed_index`` into the cloud, ``roll`` (rad; the yaw of the closing axis for
    ``top_face`` seeds, which get straight-down approaches) and ``depth`` (m).

    ``n_evaluated`` candidates were checked; ``rejected`` counts them by reason, so an empty
    result can say why."""

    X_WG: np.ndarray
    score: np.ndarray
    antipodality: np.ndarray
    top_down: np.ndarray
    offcentre: np.ndarray
    width: np.ndarray
    n_contact: np.ndarray
    seed_index: np.ndarray
    roll: np.ndarray
    depth: np.ndarray
    top_face: np.ndarray
    n_evaluated: int = 0
    rejected: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.score)

    def summary(self) -> str:
        """One line for logs: how many were found, the best score, what was rejected."""
        rej = ", ".join(f"{k}={v}" for k, v in self.rejected.items() if v)
        best = f", best score {self.score[0]:.3f}" if len(self) else ""
        return f"{len(self)} grasps from {self.n_evaluated} candidates{best}; rejected: {rej or 'none'}"


# -------------------------------------------------------------------------------------------
# input checks


def _as_cloud(p: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(p, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), found {np.shape(p)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def _as_obstacles(obstacles_W: np.ndarray | None) -> np.ndarray:
    if obstacles_W is None:
        return np.zeros((0, 2, 3))
    arr = np.asarray(obstacles_W, dtype=float)
    if arr.ndim == 2 and arr.shape == (2, 3):
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1:] != (2, 3):
        raise ValueError(f"obstacles_W must be (M, 2, 3) world boxes [lo, hi], found shape {np.shape(obstacles_W)}")
    if np.any(arr[:, 0] > arr[:, 1]):
        bad = int(np.flatnonzero(np.any(arr[:, 0] > arr[:, 1], axis=1))[0])
        raise ValueError(f"obstacle box {bad} has lo > hi: {arr[bad].tolist()}")
    return arr


def _contact_weight(curvature: np.ndarray | None, max_curvature: float, n: int) -> np.ndarray:
    """Per-point trust in the normal: 1 up to ``max_curvature / 2`` (flat or gently curved,
    sensor noise included), falling linearly to 0 at ``max_curvature`` (edges, corners)."""
    if curvature is None:
        return np.ones(n)
    c = np.asarray(curvature, dtype=float)
    if c.shape != (n,):
        raise ValueError(f"curvature must have shape ({n},) like the cloud, found {c.shape}")
    if not (max_curvature > 0):
        raise ValueError(f"max_curvature must be positive, found {max_curvature!r}")
    return np.clip(2.0 * (max_curvature - c) / max_curvature, 0.0, 1.0)


# -------------------------------------------------------------------------------------------
# candidate poses


def antipodal_candidate_frames(
    p_seed_W: np.ndarray,
    n_seed_W: np.ndarray,
    gripper: GripperSpec,
    rolls: np.ndarray,
    depths: np.ndarray,
    *,
    top_face_cos: float | None = None,
    yaw_offsets: np.ndarray | None = None,
) -> np.ndarray:
    """Candidate poses X_WG (S * R * D, 4, 4), ordered seed-major, then roll, then depth.

    For each seed point with outward normal ``n``: ``x_G = -n``; ``y_G`` is the direction
    nearest to ``-z_W`` perpendicular to ``x_G`` (for a vertical normal, where every such
    direction is horizontal, the one nearest to ``-x_W`` or ``-y_W``), rotated about ``x_G``
    by each roll; the seed sits on the fully open left finger's inner face, ``depth`` back
    from the finger tips, at ``z_G = 0``.

    Seeds on upward faces (``n_z >= top_face_cos``, when given) would get a sideways
    approach that a bin does not allow; they get straight-down approaches instead
    (``y_G = -z_W``) with the closing axis horizontal at R yaws ``yaw_offsets[s] + pi r / R``
    (default offset 0) and the seed between the jaws (``x_G = z_G = 0``), ``depth`` above
    the finger tips: that is how a flat object lying on its face is picked.
    """
    p_seed_W = _as_cloud(p_seed_W, "p_seed_W")
    n = _as_cloud(n_seed_W, "n_seed_W")
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    rolls = np.asarray(rolls, dtype=float).reshape(-1)
    depths = np.asarray(depths, dtype=float).reshape(-1)
    x = -n
    down = np.array([0.0, 0.0, -1.0])
    y0 = down - (x @ down)[:, None] * x
    norm = np.linalg.norm(y0, axis=1)
    flat = norm < 1e-6
    if flat.any():  # normal (anti)parallel to z_W: any horizontal approach; pick a stable one
        for alt in (np.array([-1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])):
            cand = alt - (x[flat] @ alt)[:, None] * x[flat]
            ok = np.linalg.norm(cand, axis=1) > 1e-6
            idx = np.flatnonzero(flat)[ok]
            y0[idx] = cand[ok]
            flat[idx] = False
        norm = np.linalg.norm(y0, axis=1)
    y0 /= norm[:, None]
    z0 = np.cross(x, y0)

    c, s = np.cos(rolls), np.sin(rolls)
    y = c[None, :, None] * y0[:, None, :] + s[None, :, None] * z0[:, None, :]  # (S, R, 3)
    z = -s[None, :, None] * y0[:, None, :] + c[None, :, None] * z0[:, None, :]
    xs = np.broadcast_to(x[:, None, :], y.shape)
    R = np.stack([xs, y, z], axis=-1)  # columns are the G axes in W: (S, R, 3, 3)

    S, Rn, D = len(p_seed_W), len(rolls), len(depths)
    p_seed_G = np.zeros((S, D, 3))
    p_seed_G[:, :, 0] = -gripper.max_gap / 2
    p_seed_G[:, :, 1] = gripper.finger_tip_y - depths[None, :]
    if top_face_cos is not None:
        top = n[:, 2] >= top_face_cos
        if top.any():
            offsets = np.zeros(S) if yaw_offsets is None else np.asarray(yaw_offsets, dtype=float).reshape(S)
            yaw = offsets[top][:, None] + np.pi * np.arange(Rn)[None, :] / Rn  # (T, R)
            x_top = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)
            y_top = np.broadcast_to(down, x_top.shape)
            R = R.copy()
            R[top] = np.stack([x_top, y_top, np.cross(x_top, y_top)], axis=-1)
            p_seed_G[top, :, 0] = 0.0
    # p_WG = p_WS - R_WG p_GS, for every (seed, roll, depth).
    offset = np.einsum("srij,sdj->srdi", R, p_seed_G)
    p_WG = p_seed_W[:, None, None, :] - offset

    X = np.zeros((S, Rn, D, 4, 4))
    X[..., :3, :3] = R[:, :, None]
    X[..., :3, 3] = p_WG
    X[..., 3, 3] = 1.0
    return X.reshape(S * Rn * D, 4, 4)


# -------------------------------------------------------------------------------------------
# evaluation


def _box_mask(x, y, z, box: np.ndarray, slabs: dict) -> np.ndarray:
    """(c, N) mask of the points inside ``box`` ``[lo, hi]`` (coordinates in G, one row per
    candidate). Box tests factor into per-axis slabs: the y-z part is cached in ``slabs``
    because several boxes share it (both fingers; the closing and finger regions)."""
    key = (float(box[0, 1]), float(box[1, 1]), float(box[0, 2]), float(box[1, 2]))
    if key not in slabs:
        slabs[key] = (y >= key[0]) & (y <= key[1]) & (z >= key[2]) & (z <= key[3])
    return slabs[key] & (x >= box[0, 0]) & (x <= box[1, 0])


def _obstacles_within_reach(obstacles_W: np.ndarray, p_WG: np.ndarray, reach: float) -> np.ndarray:
    """The obstacle boxes that any gripper at the origins ``p_WG`` (C, 3) could touch: those
    meeting the origins' bounding box grown by ``reach`` (the farthest gripper box corner
    from G). The others are farther than ``reach`` from every origin, so they cannot
    overlap, and the separating-axis test need not visit them (e.g. the other bin)."""
    if len(obstacles_W) == 0 or len(p_WG) == 0:
        return obstacles_W
    lo, hi = p_WG.min(axis=0) - reach, p_WG.max(axis=0) + reach
    near = np.all((obstacles_W[:, 0] <= hi) & (obstacles_W[:, 1] >= lo), axis=1)
    return obstacles_W[near]


_OTHER_AXES = np.array([[1, 2], [0, 2], [0, 1]])  # row k: the two axes other than k
_CYCLIC = np.array([[1, 2], [2, 0], [0, 1]])      # row i: (i + 1, i + 2) mod 3


def _boxes_overlap_obstacles(
    boxes_G: np.ndarray, R_WG: np.ndarray, p_WG: np.ndarray, obstacles_W: np.ndarray
) -> np.ndarray:
    """(C,) True where any gripper box (B, 2, 3) in G, placed at (R_WG, p_WG), overlaps any
    world axis-aligned box: separating-axis test over the 15 axes of two boxes.

    The three world axes go first, for every (pose, box, obstacle) triple at once (they
    compare the placed box's world bounding box with the obstacle); the other twelve only
    for the triples those three did not separate: in a bin most triples are (a finger far
    from most walls), and the full test on all of them was most of the cost."""
    C = len(R_WG)
    if len(obstacles_W) == 0 or C == 0:
        return np.zeros(C, dtype=bool)
    h_b = (boxes_G[:, 1] - boxes_G[:, 0]) / 2  # (B, 3)
    c_bG = (boxes_G[:, 1] + boxes_G[:, 0]) / 2
    c_bW = p_WG[:, None, :] + np.swapaxes(R_WG @ c_bG.T, 1, 2)  # (C, B, 3)
    h_o = (obstacles_W[:, 1] - obstacles_W[:, 0]) / 2  # (M, 3)
    c_o = (obstacles_W[:, 1] + obstacles_W[:, 0]) / 2
    d = c_o[None, None, :, :] - c_bW[:, :, None, :]  # (C, B, M, 3)
    extent_W = np.swapaxes(np.abs(R_WG) @ h_b.T, 1, 2)  # (C, B, 3): the placed box's half extents in W
    unseparated = np.all(np.abs(d) <= extent_W[:, :, None, :] + h_o + 1e-9, axis=-1)  # (C, B, M)
    c, b, m = np.nonzero(unseparated)
    if len(c) == 0:
        return np.zeros(C, dtype=bool)
    # The twelve other axes are the box's own (its G axes g_j, the columns of R) and the
    # cross products e_i x g_j with the world axes. Their radii and projections follow from
    # R's entries alone (R orthonormal, right-handed): g_j . g_k = delta_jk, and
    # (e_i x g_j) . g_k, (e_i x g_j) . e_m and (e_i x g_j) . d are entries of R or of
    # g_j x d, so nothing is multiplied out per axis.
    R = R_WG[c]                                     # (T, 3, 3), R[t, i, j] = e_i . g_j
    absR = np.abs(R)
    hb, ho, dt = h_b[b], h_o[m], d[c, b, m]         # (T, 3) each
    face_sep = (np.abs(np.einsum("tij,ti->tj", R, dt))
                > hb + np.einsum("tij,ti->tj", absR, ho) + 1e-9).any(axis=1)
    o1, o2 = _OTHER_AXES[:, 0], _OTHER_AXES[:, 1]  # the two axes other than each axis
    r_box = hb[:, None, o1] * absR[:, :, o2] + hb[:, None, o2] * absR[:, :, o1]  # (T, i, j)
    r_obs = ho[:, o1, None] * absR[:, o2, :] + ho[:, o2, None] * absR[:, o1, :]
    nxt, prv = _CYCLIC[:, 0], _CYCLIC[:, 1]
    proj = np.abs(R[:, nxt, :] * dt[:, prv, None] - R[:, prv, :] * dt[:, nxt, None])  # |(g_j x d)_i|
    cross_sep = (proj > r_box + r_obs + 1e-9).any(axis=(1, 2))
    overlapping = ~(face_sep | cross_sep)
    hit = np.zeros(C, dtype=bool)
    hit[c[overlapping]] = True
    return hit


def evaluate_grasps(
    p_W: np.ndarray,
    n_W: np.ndarray,
    X_WG: np.ndarray,
    gripper: GripperSpec,
    *,
    obstacles_W: np.ndarray | None = None,
    curvature: np.ndarray | None = None,
    max_curvature: float = 0.03,
    recentre: bool = True,
    approach_distance: float = 0.0,
    min_contact_points: int = 5,
    min_width: float | None = None,
    min_top_down: float = -1.0,
    contact_band: float = 0.005,
    max_contact_angle_deg: float = 30.0,
    top_down_weight: float = 0.5,
    offcentre_weight: float = 0.1,
    obstacles_between_jaws: bool = True,
    max_chunk_elements: int = 2_000_000,
) -> GraspEvaluation:
    """Check and score given gripper poses ``X_WG`` (C, 4, 4) against the cloud ``p_W``
    with unit normals ``n_W`` (both (N, 3) in W); see the module docstring for the checks
    and the score. ``obstacles_W`` (M, 2, 3) are world boxes ``[lo, hi]`` the gripper must
    not touch. ``curvature`` (N,) is the optional surface variation that discounts edge
    normals (see the module docstring). With ``recentre`` the poses are first shifted along
    ``x_G`` to centre the points between the jaws (returned in the result's ``X_WG``).
    ``approach_distance`` (m) sweeps the gripper's boxes back along ``-y_G`` for both the
    cloud and the obstacle checks (the straight final approach from the pre-grasp pose).
    ``min_top_down`` rejects approaches with ``y_G . (-z_W)`` below it ("approach_direction",
    e.g. 0.2 keeps only approaches from above); ``min_width`` (m, default: the closed pads'
    gap) rejects objects thinner than that between the jaws ("too_thin"; with one camera a
    raise to about a centimetre drops candidates that hold a single visible face).
    Candidates are processed in chunks of about ``max_chunk_elements`` candidate-point
    pairs to bound memory.
    """
    p_W = _as_cloud(p_W, "p_W")
    n_W = _as_cloud(n_W, "n_W")
    if n_W.shape != p_W.shape:
        raise ValueError(f"n_W must match p_W's shape {p_W.shape}, found {n_W.shape}")
    X_WG = np.asarray(X_WG, dtype=float)
    if X_WG.ndim == 2:
        X_WG = X_WG[None]
    if X_WG.ndim != 3 or X_WG.shape[1:] != (4, 4):
        raise ValueError(f"X_WG must be (C, 4, 4) poses, found shape {np.shape(X_WG)}")
    R_all = X_WG[:, :3, :3]
    err = np.abs(np.einsum("cji,cjk->cik", R_all, R_all) - np.eye(3)).max(axis=(1, 2))
    if len(X_WG) and (err.max() > 1e-6 or np.any(np.linalg.det(R_all) < 0)):
        bad = int(np.argmax(err)) if err.max() > 1e-6 else int(np.flatnonzero(np.linalg.det(R_all) < 0)[0])
        raise ValueError(f"X_WG[{bad}] does not hold a rotation (R^T R - I up to {err[bad]:.2e}, or det < 0)")
    if len(p_W) == 0:
        raise ValueError("the point cloud is empty: nothing to grasp")
    if approach_distance < 0:
        raise ValueError(f"approach_distance must be >= 0, found {approach_distance}")
    obstacles = _as_obstacles(obstacles_W)
    min_width = gripper.pad_gap(0.0) if min_width is None else float(min_width)
    if not (0.0 < max_contact_angle_deg < 90.0):
        raise ValueError(f"max_contact_angle_deg must be in (0, 90), found {max_contact_angle_deg!r}")
    cone_cos = np.float32(np.cos(np.deg2rad(max_contact_angle_deg)))
    weight = _contact_weight(curvature, max_curvature, len(p_W)).astype(np.float32)

    C, N = len(X_WG), len(p_W)
    closing = gripper.closing_region()
    contact = gripper.contact_region()
    swept = gripper.swept_collision_boxes(approach_distance)  # palm, left, right, fully open
    # An obstacle between the open jaws would be squeezed with the object: a bin wall with
    # one finger inside the bin and the other outside it, both clear of it (the object stays
    # when the gripper lifts). ``obstacles_between_jaws=False`` skips that (older labels).
    blocking = np.concatenate([swept, closing[None]]) if obstacles_between_jaws else swept
    finger_half_z = gripper.finger_size[2] / 2
    corners_G = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing="ij"), -1).reshape(8, 3)
    reach = float(np.linalg.norm(np.where(corners_G[None] == 0, blocking[:, None, 0], blocking[:, None, 1]),
                                 axis=-1).max())

    out_X = X_WG.copy()
    reason_code = np.full(C, -1, dtype=int)
    antipodality = np.zeros(C)
    width = np.zeros(C)
    offcentre = np.zeros(C)
    n_contact = np.zeros(C, dtype=int)
    chunk = max(1, int(max_chunk_elements) // N)

    p32T = np.ascontiguousarray(p_W.T, dtype=np.float32)
    n32T = np.ascontiguousarray(n_W.T, dtype=np.float32)
    for start in range(0, C, chunk):
        sl = slice(start, min(C, start + chunk))
        R = X_WG[sl, :3, :3]
        t = X_WG[sl, :3, 3]
        # Cloud in each candidate's frame, p_G = R_WG^T (p_W - p_WG), in float32 (0.1 um
        # rounding at metre scale) to halve the memory traffic of the (c, N) masks below.
        # One (c, 3) x (3, N) product per axis keeps each coordinate contiguous in memory;
        # einsum rather than BLAS matmul, whose threads only contend on these thin products.
        R32 = R.astype(np.float32)
        t_G = np.einsum("cj,cji->ci", t, R).astype(np.float32)  # p_WG in G axes
        x = np.einsum("cj,jn->cn", R32[:, :, 0], p32T) - t_G[:, 0:1]  # (c, N)
        y = np.einsum("cj,jn->cn", R32[:, :, 1], p32T) - t_G[:, 1:2]
        z = np.einsum("cj,jn->cn", R32[:, :, 2], p32T) - t_G[:, 2:3]
        nx = np.einsum("cj,jn->cn", R32[:, :, 0], n32T)  # normals' component along x_G

        in_closing = _box_mask(x, y, z, closing, {})
        has_points = in_closing.any(axis=1)
        if recentre:
            xmin = np.where(in_closing, x, np.inf).min(axis=1)
            xmax = np.where(in_closing, x, -np.inf).max(axis=1)
            shift = np.where(has_points, (np.where(has_points, xmin, 0.0) + np.where(has_points, xmax, 0.0)) / 2, 0.0)
            x = x - shift.astype(np.float32)[:, None]
            out_X[sl, :3, 3] = t + shift[:, None] * R[:, :, 0]

        # A box translated along its own y axis sweeps exactly a longer box: checking the
        # swept boxes covers the whole straight approach, not just its two ends.
        near = _obstacles_within_reach(obstacles, out_X[sl, :3, 3], reach)
        hits_obstacle = _boxes_overlap_obstacles(blocking, R, out_X[sl, :3, 3], near)
        from_below = -R[:, 2, 1] < min_top_down

        # Each further stage only looks at the candidates the previous one kept.
        rows = np.flatnonzero(has_points & ~hits_obstacle & ~from_below)
        x, y, z, nx = x[rows], y[rows], z[rows], nx[rows]
        slabs: dict[tuple[float, ...], np.ndarray] = {}
        hit = np.zeros(len(rows), dtype=bool)
        for box in swept:
            hit |= _box_mask(x, y, z, box, slabs).any(axis=1)
        collides = np.zeros(len(R), dtype=bool)
        collides[rows] = hit

        keep = ~hit
        alive = rows[keep]
        x, y, z, nx = x[keep], y[keep], z[keep], nx[keep]
        in_contact = _box_mask(x, y, z, contact, {})
        count_a = in_contact.sum(axis=1)
        # The jaws stop at the object's extremes in the whole closing region (the fingers
        # are rigid plates); that is also where a camera that misses the far face still
        # sees the object's full width (e.g. its top face between the jaws). The jaws'
        # contacts are the points in front of the pads near those extremes.
        between = _box_mask(x, y, z, closing, {})
        some = between.any(axis=1)
        cmin = np.where(between, x, np.inf).min(axis=1)
        cmax = np.where(between, x, -np.inf).max(axis=1)
        cmin, cmax = np.where(some, cmin, 0.0), np.where(some, cmax, 0.0)
        left = in_contact & (x <= (cmin + contact_band)[:, None])
        right = in_contact & (x >= (cmax - contact_band)[:, None])
        # Outward normals at the left jaw must face it (-x_G), at the right jaw +x_G: one
        # visible face seen from both jaws' bands (a thin sliver) scores for one jaw only.
        # Per point: how deep inside the contact cone around the closing axis its normal lies
        # (1 along the axis, 0 at max_contact_angle or beyond).
        faces_left = np.clip((-nx - cone_cos) / (1 - cone_cos), 0, 1) * weight[None, :]
        faces_right = np.clip((nx - cone_cos) / (1 - cone_cos), 0, 1) * weight[None, :]
        a_left = np.where(left, faces_left, 0).sum(axis=1, dtype=float) / np.maximum(left.sum(axis=1), 1)
        a_right = np.where(right, faces_right, 0).sum(axis=1, dtype=float) / np.maximum(right.sum(axis=1), 1)
        touching = left | right
        zmean = np.where(touching, z, 0).sum(axis=1, dtype=float) / np.maximum(touching.sum(axis=1), 1)

        count = np.zeros(len(R), dtype=int)
        w = np.zeros(len(R))
        anti = np.zeros(len(R))
        off = np.zeros(len(R))
        count[alive] = count_a
        w[alive] = cmax - cmin
        anti[alive] = 0.5 * (a_left + a_right)
        off[alive] = np.abs(zmean) / finger_half_z

        checks = (
            from_below,
            ~has_points,
            hits_obstacle,
            collides,
            count < min_contact_points,
            w < min_width,
        )
        code = np.full(len(R), -1, dtype=int)
        for i in reversed(range(len(checks))):  # first failing check wins
            code[checks[i]] = i
        reason_code[sl] = code
        antipodality[sl] = anti
        width[sl] = w
        offcentre[sl] = off
        n_contact[sl] = count

    top_down = -X_WG[:, 2, 1]  # y_G . (-z_W)
    valid = reason_code < 0
    score = antipodality + top_down_weight * top_down - offcentre_weight * offcentre
    score = np.where(valid, score, -np.inf)
    names = np.array(("",) + REJECT_REASONS)
    return GraspEvaluation(
        X_WG=out_X,
        valid=valid,
        reason=names[reason_code + 1],
        score=score,
        antipodality=antipodality,
        top_down=top_down,
        offcentre=offcentre,
        width=width,
        n_contact=n_contact,
    )


# -------------------------------------------------------------------------------------------
# the search


def sample_antipodal_grasps(
    p_W: np.ndarray,
    n_W: np.ndarray,
    gripper: GripperSpec,
    rng: np.random.Generator,
    *,
    n_seeds: int = 100,
    n_rotations: int = 5,
    depths: tuple[float, ...] | np.ndarray = (0.01, 0.02),
    max_roll: float = np.pi / 3,
    seed_mask: np.ndarray | None = None,
    obstacles_W: np.ndarray | None = None,
    curvature: np.ndarray | None = None,
    max_curvature: float = 0.03,
    top_face_cos: float | None = 0.9,
    top_face_yaw: float | None = None,
    max_grasps: int = 10,
    **scoring,
) -> AntipodalGrasps:
    """Sample antipodal candidates on the cloud ``p_W`` (normals ``n_W``, outward, unit) and
    return the best ``max_grasps`` valid ones, best first.

    ``n_seeds`` seed points are drawn without replacement with ``rng`` (from the points where
    ``seed_mask`` is True, when given: e.g. the hybrid's predicted image region, while
    collisions are still checked against the whole cloud); each seed gives ``n_rotations``
    rolls about the closing axis, evenly spaced in ``[-max_roll, max_roll]`` (0 alone when
    ``n_rotations == 1``), times ``len(depths)`` finger depths (m past the seed). With
    ``curvature`` (N,), seeds come only from points whose surface variation is below
    ``max_curvature`` (edges have no trustworthy normal to close along). Seeds on upward
    faces (``n_z >= top_face_cos``; None: off) get straight-down approaches at
    ``n_rotations`` yaws (randomly offset per seed) instead of rolls, see
    :func:`antipodal_candidate_frames`; ``roll`` then holds the yaw and ``top_face`` is set.
    ``top_face_yaw`` (rad) fixes those yaws' offset for every seed (e.g. the closing axis
    across the object's narrow side), so that the first of them lies along it.
    ``obstacles_W``, ``curvature``, ``max_curvature`` and ``**scoring`` (``recentre``,
    ``approach_distance``, ``min_contact_points``, ``min_width``, ``min_top_down``,
    ``contact_band``, ``max_contact_angle_deg``, ``top_down_weight``, ``offcentre_weight``,
    ``obstacles_between_jaws``, ``max_chunk_elements``) go to :func:`evaluate_grasps`. Filters passed here act before
    the best ``max_grasps`` are chosen, so they never empty an otherwise non-empty result
    the way filtering the returned grasps afterwards can.
    """
    p_W = _as_cloud(p_W, "p_W")
    n_W = _as_cloud(n_W, "n_W")
    if n_W.shape != p_W.shape:
        raise ValueError(f"n_W must match p_W's shape {p_W.shape}, found {n_W.shape}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, found {type(rng).__name__}")
    if n_seeds < 1 or n_rotations < 1 or max_grasps < 1:
        raise ValueError("n_seeds, n_rotations and max_grasps must be >= 1")
    depths = np.asarray(depths, dtype=float).reshape(-1)
    if len(depths) == 0 or np.any(depths < 0) or np.any(depths > gripper.finger_size[1]):
        raise ValueError(f"depths must be 1+ values in [0, finger length {gripper.finger_size[1]}], found {depths.tolist()}")
    unknown = set(scoring) - {
        "recentre", "approach_distance", "min_contact_points", "min_width", "min_top_down",
        "contact_band", "max_contact_angle_deg", "top_down_weight", "offcentre_weight",
        "obstacles_between_jaws", "max_chunk_elements",
    }
    if unknown:
        raise TypeError(f"unknown scoring option(s): {sorted(unknown)}")

    eligible = np.arange(len(p_W))
    if seed_mask is not None:
        seed_mask = np.asarray(seed_mask, dtype=bool)
        if seed_mask.shape != (len(p_W),):
            raise ValueError(f"seed_mask must be a ({len(p_W)},) bool mask, found shape {seed_mask.shape}")
        eligible = np.flatnonzero(seed_mask)
    if curvature is not None:
        trusted = _contact_weight(curvature, max_curvature, len(p_W)) > 0
        eligible = eligible[trusted[eligible]]
    seeds = rng.choice(eligible, size=min(n_seeds, len(eligible)), replace=False) if len(eligible) else eligible
    rolls = np.linspace(-max_roll, max_roll, n_rotations) if n_rotations > 1 else np.zeros(1)

    yaw_offsets = rng.uniform(0.0, np.pi / n_rotations, size=len(seeds))
    if top_face_yaw is not None:
        yaw_offsets[:] = float(top_face_yaw)
    X = antipodal_candidate_frames(
        p_W[seeds], n_W[seeds], gripper, rolls, depths, top_face_cos=top_face_cos, yaw_offsets=yaw_offsets
    )
    ev = evaluate_grasps(
        p_W, n_W, X, gripper, obstacles_W=obstacles_W, curvature=curvature, max_curvature=max_curvature, **scoring
    )

    seed_of = np.repeat(seeds, len(rolls) * len(depths))
    depth_of = np.tile(depths, len(seeds) * len(rolls))
    top_face = np.zeros(len(seeds), dtype=bool)
    if top_face_cos is not None:
        n_seed = n_W[seeds] / np.linalg.norm(n_W[seeds], axis=1, keepdims=True)
        top_face = n_seed[:, 2] >= top_face_cos
    yaws = yaw_offsets[:, None] + np.pi * np.arange(len(rolls))[None, :] / len(rolls)
    per_seed_roll = np.where(top_face[:, None], yaws, rolls[None, :])  # (S, R)
    roll_of = np.repeat(per_seed_roll.reshape(-1), len(depths))
    top_of = np.repeat(top_face, len(rolls) * len(depths))
    valid = np.flatnonzero(ev.valid)
    best = valid[np.argsort(-ev.score[valid], kind="stable")][:max_grasps]
    return AntipodalGrasps(
        X_WG=ev.X_WG[best],
        score=ev.score[best],
        antipodality=ev.antipodality[best],
        top_down=ev.top_down[best],
        offcentre=ev.offcentre[best],
        width=ev.width[best],
        n_contact=ev.n_contact[best],
        seed_index=seed_of[best],
        roll=roll_of[best],
        depth=depth_of[best],
        top_face=top_of[best],
        n_evaluated=len(ev),
        rejected=ev.rejection_counts(),
    )
