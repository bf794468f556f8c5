"""Travel order of the viewpoints: nearest neighbour + 2-opt on the arm's transit time."""

import numpy as np

from prospect_flow.planning.ordering import path_time, transit_times, travel_order


def _level(n):
    return np.repeat(np.eye(3)[None], n, axis=0)


def test_points_on_a_line_are_visited_end_to_end():
    rng = np.random.default_rng(3)
    x = rng.permutation(20) * 0.01
    t = np.column_stack([x, np.zeros(20), np.zeros(20)])
    order = travel_order(t, _level(20), start=(np.array([-0.05, 0.0, 0.0]), np.eye(3)))
    assert np.all(np.diff(x[order]) > 0)  # from the start at the left end, straight to the right


def test_the_order_is_a_permutation_no_longer_than_plan_order_and_deterministic():
    rng = np.random.default_rng(0)
    n = 60
    t = rng.uniform(-0.2, 0.2, size=(n, 3))
    from scipy.spatial.transform import Rotation

    r = Rotation.from_rotvec(rng.normal(0, 0.3, size=(n, 3))).as_matrix()
    start = (np.zeros(3), np.eye(3))
    order = travel_order(t, r, start=start)
    assert sorted(order.tolist()) == list(range(n))
    assert np.array_equal(order, travel_order(t, r, start=start))
    cost = transit_times(np.vstack([start[0], t]), np.concatenate([start[1][None], r]), speed_m_s=0.25,
                         angular_speed_rad_s=1.0)
    planned = path_time(cost[1:, 1:], np.arange(n), cost[0, 1:])
    ordered = path_time(cost[1:, 1:], order, cost[0, 1:])
    assert ordered < 0.6 * planned  # random order is far from short


def test_turns_cost_time_like_the_arm():
    t = np.zeros((2, 3))
    from scipy.spatial.transform import Rotation

    r = np.stack([np.eye(3), Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()])
    cost = transit_times(t, r, speed_m_s=0.25, angular_speed_rad_s=1.0)
    assert cost[0, 1] == cost[1, 0] and abs(cost[0, 1] - 0.5) < 1e-9 and cost[0, 0] == 0.0
