import numpy as np
import pytest

from bc2rl.envs.kinematics import arm_geometry, planar_ik, planar_points, tool_position


def test_geometry_from_urdf():
    g = arm_geometry()
    np.testing.assert_allclose(g.lower, [-np.pi, -1.5, -1.5, -1.7])
    np.testing.assert_allclose(g.upper, [np.pi, 1.5, 1.4, 1.97])
    # reach from the joint2 axis at full extension (arm straight along x from joint3): 0.380 m
    assert g.forearm[0] + g.hand[0] + np.hypot(*g.upper_arm) == pytest.approx(0.380, abs=0.002)
    tool = planar_points(np.zeros(3))[-1]
    np.testing.assert_allclose(tool, [0.012 + 0.024 + 0.124 + 0.126, 0.017 + 0.0595 + 0.128])


def test_fk_matches_pybullet(make):
    env = make("reach-valve").unwrapped
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform([-1.0, -1.0, -1.0, -1.0], [1.0, 1.0, 1.0, 1.0])
        env.robot.reset(q)
        np.testing.assert_allclose(env.robot.tool_position(), tool_position(q), atol=1e-6)


@pytest.mark.parametrize("target", [(0.27, 0.135), (0.233, 0.169), (0.27, 0.204), (0.20, 0.25)])
def test_planar_ik_solves(target):
    sol = planar_ik(np.array(target), 0.0, (-0.3, 0.4))
    assert sol is not None
    np.testing.assert_allclose(planar_points(np.array([*sol, 0.0]))[-1], target, atol=1e-9)


def test_planar_ik_out_of_reach():
    assert planar_ik(np.array([0.6, 0.1]), 0.0, (0.0, 0.0)) is None
