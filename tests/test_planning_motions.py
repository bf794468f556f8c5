"""Safe motions between viewpoints: retreat, transit, approach; every segment checked at <= 5 mm."""

import numpy as np
import pytest

from prospect_flow.errors import ConfigError
from prospect_flow.planning.motions import MotionConfig, check_segment, safe_path

DOWN = np.diag([1.0, -1.0, -1.0])  # tool z pointing down at the object


def wall_clearance(x_wall=0.0, top=0.10, thickness=0.01):
    """Distance from the tool point to a wall x in [x_wall, x_wall + thickness], z <= top (a fin on the table);
    it carries no state (what it is given it gives back)."""
    def clearance(t, r, state):  # (n, 3), (n, 3, 3), state -> (n,), state
        dx = np.maximum(np.maximum(x_wall - t[:, 0], 0.0), t[:, 0] - (x_wall + thickness))
        dz = np.maximum(t[:, 2] - top, 0.0)
        return np.hypot(dx, dz), state
    return clearance


def test_a_direct_transit_is_kept_when_clear():
    a, b = (np.array([-0.1, 0.0, 0.2]), DOWN), (np.array([0.1, 0.0, 0.2]), DOWN)
    via, check, _ = safe_path(a, b, clearance=wall_clearance(top=0.05), config=MotionConfig(), top_z_m=0.05)
    assert len(via) == 2 and np.allclose(via[0][0], [-0.1, 0.0, 0.25]) and np.allclose(via[1][0], [0.1, 0.0, 0.25])
    assert check.min_clearance_m >= 0.005 and check.checked >= 0.2 / 0.005


def test_a_blocked_transit_goes_over_the_object():
    a, b = (np.array([-0.1, 0.0, 0.05]), DOWN), (np.array([0.1, 0.0, 0.05]), DOWN)
    fin = wall_clearance(top=0.15)  # 15 cm fin between the viewpoints, taller than the stand-off
    via, check, _ = safe_path(a, b, clearance=fin, config=MotionConfig(), top_z_m=0.15)
    assert len(via) == 4 and via[1][0][2] == pytest.approx(0.20) and via[2][0][2] == pytest.approx(0.20)
    assert check.min_clearance_m >= 0.005


def test_no_clear_path_is_none_and_the_check_step_is_at_most_5_mm():
    a, b = (np.array([-0.1, 0.0, 0.05]), DOWN), (np.array([0.005, 0.0, 0.05]), DOWN)  # the target is in the fin
    assert safe_path(a, b, clearance=wall_clearance(top=0.15), config=MotionConfig(), top_z_m=0.15) is None
    seen = []
    check_segment(a, (np.array([0.1, 0.0, 0.05]), DOWN), lambda t, r: seen.extend(t[:, 0]) or np.ones(len(t)),
                  step_m=0.005, step_rad=0.05)
    assert np.max(np.diff(seen)) <= 0.005 + 1e-12 and seen[0] == -0.1 and seen[-1] == pytest.approx(0.1)
    with pytest.raises(ConfigError, match="step_m"):
        MotionConfig(step_m=0)


def test_the_state_is_carried_along_each_path_and_from_one_path_into_the_next():
    """The arm's joints along a Cartesian move depend on where the last move left it: each segment is
    checked from the state the one before left, the approach from the state its transit left, the next
    path from the state the last one left at its viewpoint, and a blocked candidate leaves nothing (the
    planner once seeded each path with the viewpoint's own IK: a 1 cm boulder scan hit the rock with its
    upper arm, on another IK branch than the one checked). Here the state is the poses taken so far."""
    from prospect_flow.planning.motions import route, segment_poses

    fin = wall_clearance(top=0.15)  # between the second and the third viewpoint: the direct transit is blocked
    tools = [(np.array([x, 0.0, 0.05]), DOWN) for x in (-0.2, -0.1, 0.1)]
    blocked, states = [], []

    def clearance_at(k, t, r, taken):
        d, _ = fin(t, r, None)
        blocked.append(bool(d.min() < 0.005))
        states.append(taken + [tuple(p) for p in t])
        return d, states[-1]

    trip = route(tools, clearance_at, config=MotionConfig(), top_z_m=0.15, state=[])
    assert trip.order == (0, 1, 2) and trip.blocked == () and len(trip.paths[2]) == 4  # over the fin
    assert any(blocked)  # the direct transit was tried, and blocked
    expected, at = [], None
    for i, path in zip(trip.order, trip.paths, strict=True):
        poses = ([at] if at is not None else []) + list(path) + [tools[i]]
        for a, b in zip(poses, poses[1:], strict=False):
            expected += [tuple(p) for p in segment_poses(a, b, step_m=0.005, step_rad=0.05)[0]]
        at = tools[i]
    assert states[-1] == expected and len(expected) == trip.checked  # every pose of the kept route, in order, once
