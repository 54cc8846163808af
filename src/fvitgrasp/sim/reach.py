"""A necessary condition for a gripper pose to be reachable, without solving any IK.

The iiwa is an S-R-S arm: joints 1-3 turn about one point (the shoulder), joints 5-7 about
another (the wrist), and only the elbow (joint 4) changes the distance between the two. A
gripper pose fixes where the wrist must be (it is rigid with the gripper), so a pose whose
wrist lies nearer to the shoulder than the elbow's joint limit allows, or further than the
straight arm reaches, has no configuration at all, whatever the solver's seed. Such poses
were most of the unconstrained IK solves that failed in the slowest episodes (a tilted
grasp whose set-down in the other bin needs the wrist inside ``d_min``), each 30-60 ms of
SNOPT on a 2-core CPU before it gave up.

:meth:`ShoulderWristReach.from_planner` finds the two points and the distance range from
the planner's own plant (forward kinematics at sampled configurations) and returns None
for an arm that is not S-R-S, so the test never refuses a pose that some configuration
reaches.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ShoulderWristReach:
    """The shoulder point (world), the wrist point (in the gripper frame G) and the range of
    distances between them that the elbow's joint limits allow."""

    p_W_shoulder: np.ndarray
    p_G_wrist: np.ndarray
    d_min: float
    d_max: float

    def distance(self, X_WG: np.ndarray) -> float:
        """Shoulder-to-wrist distance (m) a gripper pose ``X_WG`` asks for."""
        X_WG = np.asarray(X_WG, dtype=float)
        return float(np.linalg.norm(X_WG[:3, :3] @ self.p_G_wrist + X_WG[:3, 3] - self.p_W_shoulder))

    def margin(self, pos_tol: float, theta_tol: float) -> float:
        """How far (m) the wrist may move while G stays within an IK's box of ``pos_tol`` on
        each axis and ``theta_tol`` (rad) of its orientation."""
        return float(np.sqrt(3.0) * pos_tol + np.linalg.norm(self.p_G_wrist) * theta_tol) + 1e-4

    def refusal(self, X_WG: np.ndarray, pos_tol: float, theta_tol: float) -> str:
        """Why no configuration puts G at ``X_WG`` within the tolerances; "" when the
        shoulder-to-wrist distance is within reach (which does not make the pose reachable)."""
        d, m = self.distance(X_WG), self.margin(pos_tol, theta_tol)
        if d < self.d_min - m:
            return (f"its wrist would be {d:.3f} m from the shoulder, nearer than the elbow's limit allows "
                    f"({self.d_min:.3f} m)")
        if d > self.d_max + m:
            return f"its wrist would be {d:.3f} m from the shoulder, beyond the arm's reach ({self.d_max:.3f} m)"
        return ""

    @classmethod
    def from_planner(cls, planner, elbow: int = 3, n_samples: int = 24,
                     tol: float = 1e-6) -> ShoulderWristReach | None:
        """The points and range for ``planner``'s arm (a :class:`~fvitgrasp.sim.planner.MotionPlanner`:
        its ``X_WG``, link frames and joint limits); None when its kinematics are not S-R-S
        about joint ``elbow`` (0-based), checked at ``n_samples`` random configurations."""
        plant, context = planner.plant, planner.plant_context
        lo, hi = planner.q_lower, planner.q_upper
        rng = np.random.default_rng(0)
        qs = [rng.uniform(lo, hi) for _ in range(n_samples)]

        def link_pose(i: int, q: np.ndarray) -> np.ndarray:
            plant.SetPositions(context, planner.full_q(q))
            frame = plant.GetFrameByName(f"iiwa_link_{i}", planner.handles.iiwa)
            return frame.CalcPoseInWorld(context).GetAsMatrix4()

        # the shoulder: a point fixed in the world and in link 2; the wrist: one fixed in link 5 and in G
        shoulder_rows = [(np.hstack([np.eye(3), -X[:3, :3]]), X[:3, 3]) for X in (link_pose(2, q) for q in qs)]
        wrist_rows = []
        for q in qs:
            X5, XG = link_pose(5, q), planner.X_WG(q)
            wrist_rows.append((np.hstack([X5[:3, :3], -XG[:3, :3]]), XG[:3, 3] - X5[:3, 3]))
        points = []
        for rows in (shoulder_rows, wrist_rows):
            A, b = np.vstack([r[0] for r in rows]), np.concatenate([r[1] for r in rows])
            x = np.linalg.lstsq(A, b, rcond=None)[0]
            if np.max(np.abs(A @ x - b)) > tol:
                return None
            points.append(x)
        p_W_shoulder, p_G_wrist = points[0][:3], points[1][3:]

        def dist(q: np.ndarray) -> float:
            X_WG = planner.X_WG(q)
            return float(np.linalg.norm(X_WG[:3, :3] @ p_G_wrist + X_WG[:3, 3] - p_W_shoulder))

        # the distance must depend on the elbow alone
        for q in qs[:6]:
            q_elbow_only = np.zeros_like(q)
            q_elbow_only[elbow] = q[elbow]
            if abs(dist(q) - dist(q_elbow_only)) > 1e-6:
                return None
        grid = np.unique(np.concatenate([np.linspace(lo[elbow], hi[elbow], 181),
                                         np.clip([0.0], lo[elbow], hi[elbow])]))
        ds = []
        for a in grid:
            q = np.zeros(len(lo))
            q[elbow] = a
            ds.append(dist(q))
        return cls(p_W_shoulder, p_G_wrist, min(ds), max(ds))
