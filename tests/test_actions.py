import numpy as np
import pytest

from bc2rl.envs.actions import action_space, from_increments, increments_to_index, index_to_increments, to_increments


@pytest.mark.parametrize("n", [2, 3, 4])
def test_discrete_index_round_trip(n):
    for k in range(2 * n):
        inc = index_to_increments(k, n)
        assert inc.dtype == np.float32 and inc.shape == (n,)
        assert np.count_nonzero(inc) == 1
        i = k // 2
        assert inc[i] == pytest.approx(0.03 if k % 2 == 0 else -0.03)  # 2i up, 2i+1 down
        assert increments_to_index(inc) == k


def test_continuous_scaling_and_inverse():
    a = np.array([0.5, -1.0], dtype=np.float32)
    inc = to_increments(a, 2, continuous=True)
    np.testing.assert_allclose(inc, [0.015, -0.03], rtol=1e-6)
    np.testing.assert_allclose(from_increments(inc, continuous=True), a, rtol=1e-6)
    np.testing.assert_allclose(to_increments([3.0, -3.0], 2, continuous=True), [0.03, -0.03], rtol=1e-6)


def test_bad_actions_are_refused():
    with pytest.raises(ValueError, match="outside 0..3"):
        index_to_increments(4, 2)
    with pytest.raises(ValueError, match="moves no joint"):
        increments_to_index(np.zeros(2))


def test_action_spaces():
    assert action_space(2, False).n == 4
    assert action_space(3, True).shape == (3,)


def test_nearest_index_maps_any_command_onto_a_discrete_action():
    from bc2rl.envs.actions import nearest_index

    for k in range(4):  # a recorded command maps back to its own action
        assert nearest_index(index_to_increments(k, 2)) == k
    for k in range(6):
        assert nearest_index(index_to_increments(k, 2, gripper=True), gripper=True) == k
    assert nearest_index([0.004, -0.011]) == 3  # the largest increment, with its sign
    assert nearest_index([0.0, 0.0]) == 0  # a command that moves nothing still gets an action
    # each component in its own unit: 0.02 rad is 2/3 of a step, a 0.4 gripper command 2/5 of one
    assert nearest_index([0.02, 0.0, -0.4], gripper=True) == 0
    assert nearest_index([0.01, 0.0, -0.6], gripper=True) == 5
