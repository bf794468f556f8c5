"""The order the arm visits the viewpoints in: nearest neighbour, then 2-opt, on the arm's transit time.

The transit time between two tool poses is the arm's own model of a move (the sim arm's, and a UR
moveL's at constant speed): the longer of the straight-line distance at `speed_m_s` and the turn at
`angular_speed_rad_s`. A plan's viewpoints come in Algorithm 1's order (voxel order), which sends the
arm back and forth across the object; ordering them is a travelling-salesman path from the arm's
start pose, solved well enough by a nearest-neighbour tour improved by 2-opt until no reversal of a
stretch of the path shortens it (Croes 1958). Deterministic: ties break by index.

    order = travel_order(translations, rotations, start=(t0, r0))
    viewpoints = [viewpoints[i] for i in order]
"""

from __future__ import annotations

import numpy as np

__all__ = ["path_time", "transit_times", "travel_order"]


def _quaternions(rotations: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rotations).as_quat()


def transit_times(
    translations: np.ndarray, rotations: np.ndarray, *, speed_m_s: float, angular_speed_rad_s: float
) -> np.ndarray:
    """(n, n) s: the arm's move time between every pair of tool poses (translations (n, 3) m, rotations (n, 3, 3))."""
    t = np.asarray(translations, dtype=float)
    q = _quaternions(np.asarray(rotations, dtype=float))
    distance = np.linalg.norm(t[:, None, :] - t[None, :, :], axis=-1)
    turn = 2.0 * np.arccos(np.clip(np.abs(q @ q.T), 0.0, 1.0))
    return np.maximum(distance / speed_m_s, turn / angular_speed_rad_s)


def path_time(cost: np.ndarray, order: np.ndarray, start: np.ndarray | None = None) -> float:
    """Total transit time (s) of visiting `order` with pairwise `cost`, from `start` ((n,) s to each) if given."""
    order = np.asarray(order)
    total = float(cost[order[:-1], order[1:]].sum()) if order.size > 1 else 0.0
    return total + (float(start[order[0]]) if start is not None and order.size else 0.0)


def travel_order(
    translations: np.ndarray,
    rotations: np.ndarray,
    *,
    start: tuple[np.ndarray, np.ndarray] | None = None,
    speed_m_s: float = 0.25,
    angular_speed_rad_s: float = 1.0,
    max_passes: int = 50,
) -> np.ndarray:
    """A short visiting order (permutation of range(n)) of the tool poses, from `start` (translation,
    rotation) if given, else from the first pose. An open path: the arm does not come back."""
    n = len(translations)
    if n <= 2:
        return np.arange(n)
    t = np.asarray(translations, dtype=float)
    r = np.asarray(rotations, dtype=float)
    if start is not None:
        t = np.vstack([np.asarray(start[0], dtype=float)[None], t])
        r = np.concatenate([np.asarray(start[1], dtype=float)[None], r])
    cost = transit_times(t, r, speed_m_s=speed_m_s, angular_speed_rad_s=angular_speed_rad_s)
    path = _nearest_neighbour(cost)
    path = _two_opt(cost, path, max_passes=max_passes)
    return path[1:] - 1 if start is not None else path


def _nearest_neighbour(cost: np.ndarray) -> np.ndarray:
    n = cost.shape[0]
    visited = np.zeros(n, dtype=bool)
    path = np.empty(n, dtype=np.int64)
    path[0], visited[0] = 0, True
    for k in range(1, n):
        row = np.where(visited, np.inf, cost[path[k - 1]])
        path[k] = int(np.argmin(row))  # argmin: the lowest index among ties
        visited[path[k]] = True
    return path


def _two_opt(cost: np.ndarray, path: np.ndarray, *, max_passes: int) -> np.ndarray:
    """Reverse path[i+1..j] while that shortens the open path (the best j per i, vectorised); path[0],
    the start, never moves."""
    path = path.copy()
    n = path.size
    for _ in range(max_passes):
        improved = False
        for i in range(n - 2):
            a, b = path[i], path[i + 1]
            j = np.arange(i + 2, n)
            c = path[j]
            d = np.where(j + 1 < n, path[np.minimum(j + 1, n - 1)], -1)
            old = cost[a, b] + np.where(d >= 0, cost[c, np.maximum(d, 0)], 0.0)
            new = cost[a, c] + np.where(d >= 0, cost[b, np.maximum(d, 0)], 0.0)
            gain = old - new
            k = int(np.argmax(gain))
            if gain[k] > 1e-12:
                jj = int(j[k])
                path[i + 1 : jj + 1] = path[i + 1 : jj + 1][::-1].copy()
                improved = True
        if not improved:
            break
    return path
