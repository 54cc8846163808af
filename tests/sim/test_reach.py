"""The shoulder-wrist reach test: it never refuses a pose some configuration reaches, and the
poses it refuses have no IK solution."""

import numpy as np
import pytest


@pytest.fixture(scope="module")
def planner(drake_models):
    from fvitgrasp.sim.planner import MotionPlanner
    from fvitgrasp.sim.scenario import Scenario

    return MotionPlanner(Scenario("004_sugar_box", 0))


def test_the_iiwa_is_found_to_be_shoulder_elbow_wrist(planner):
    reach = planner.reach
    assert reach is not None
    assert 0.3 < reach.d_min < reach.d_max < 0.9
    # the shoulder sits on joint 1's axis (the base's vertical), the wrist on G's approach axis
    assert np.allclose(reach.p_W_shoulder[:2], planner.X_WG(np.zeros(7))[:2, 3], atol=1e-6)
    assert abs(reach.p_G_wrist[0]) < 1e-6 and abs(reach.p_G_wrist[2]) < 1e-6 and reach.p_G_wrist[1] < -0.1


def test_no_configuration_within_the_joint_limits_is_refused(planner):
    rng = np.random.default_rng(1)
    ds = []
    for _ in range(300):
        q = rng.uniform(planner.q_lower, planner.q_upper)
        X = planner.X_WG(q)
        assert planner.reach.refusal(X, 0.0, 0.0) == ""
        ds.append(planner.reach.distance(X))
    # and the range is tight: configurations come within a few millimetres of both ends
    elbow_limit = np.array([0, 0, 0, planner.q_upper[3], 0, 0, 0])
    assert planner.reach.distance(planner.X_WG(elbow_limit)) == pytest.approx(planner.reach.d_min, abs=1e-6)
    assert planner.reach.distance(planner.X_WG(np.zeros(7))) == pytest.approx(planner.reach.d_max, abs=1e-6)
    assert planner.reach.d_min <= min(ds) and max(ds) <= planner.reach.d_max


@pytest.mark.parametrize("beyond", [-0.02, 0.02])
def test_a_pose_whose_wrist_the_elbow_cannot_place_is_refused_and_has_no_ik_solution(planner, beyond):
    """2 cm nearer the shoulder than the elbow's limit allows (or beyond the straight arm):
    refused without a solve, and SNOPT from several seeds finds nothing either."""
    from fvitgrasp.sim.planner import POS_TOL, THETA_TOL

    reach = planner.reach
    q = np.array([0.2, 0.6, 0.0, planner.q_upper[3] if beyond < 0 else 0.0, 0.0, 0.5, 0.0])
    X = planner.X_WG(q)
    wrist_W = X[:3, :3] @ reach.p_G_wrist + X[:3, 3]
    away = (wrist_W - reach.p_W_shoulder) / np.linalg.norm(wrist_W - reach.p_W_shoulder)
    X[:3, 3] += beyond * away  # the wrist moves with G
    assert "wrist" in planner.out_of_reach(X)
    n0 = planner.n_ik
    assert planner.solve_ik(X, q) is None and planner.n_ik == n0  # no solve spent
    home = np.zeros(7)
    for seed in (q, home, np.clip(q + 0.3, planner.q_lower, planner.q_upper)):
        assert planner._solve_ik(X, seed, seed, POS_TOL, THETA_TOL, None, planner.open_width) is None
    # half the IK's tolerance short of the range's end (a pose the tolerances may reach) is not refused
    X[:3, 3] -= (beyond - np.sign(beyond) * 0.5 * reach.margin(POS_TOL, THETA_TOL)) * away
    assert planner.out_of_reach(X) == ""


def test_an_arm_that_is_not_shoulder_elbow_wrist_gets_no_test(planner, monkeypatch):
    """A gripper mounted off the wrist's centre (G's pose shifted with joint 7) breaks the
    structure the test relies on: no test, rather than a wrong one."""
    from fvitgrasp.sim.reach import ShoulderWristReach

    real = planner.X_WG

    def offset_mount(q7):
        X = real(q7)
        X[:3, 3] += 0.05 * np.array([np.cos(q7[6]), np.sin(q7[6]), 0.0])
        return X

    monkeypatch.setattr(planner, "X_WG", offset_mount)
    assert ShoulderWristReach.from_planner(planner) is None
