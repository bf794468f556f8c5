"""Which cloud points a spectrum belongs to: the fiber's acceptance cone (paper Algorithm 2).

The cone has its apex at the fiber tip, a unit axis pointing at the surface, half-angle
asin(NA) and length d + ε (d = max of the ToF ranges, ε the subsurface margin).
`delaunay_reference` is the paper's method (sampled cone → convex hull → Delaunay → contains);
`ConeAssociator` gives the exact cone through a voxel-grid prefilter, batched over viewpoints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "DEFAULT_EPSILON_M",
    "DEFAULT_NA",
    "ConeAssociator",
    "cone_depth",
    "cone_triangulation",
    "delaunay_reference",
    "footprint_area",
    "half_angle",
]

DEFAULT_NA = 0.5  # fiber NA 0.50 (Thorlabs, 400 µm core)
DEFAULT_EPSILON_M = 0.005  # subsurface margin ε: the paper gives no value; 5 mm covers scan noise
_MAX_CELLS_PER_AXIS = 1 << 20  # keeps the linear cell key inside int64
_CELLS_PER_RADIUS = 2.0  # grid cell = footprint radius / 2..4 (finer cells cost more than they save)
_CANDIDATE_BUDGET = 1 << 21  # candidate points tested per vectorised step (~200 MB of temporaries)
_MIN_CELL_M = 2.0**-40  # floor of the cell size (sub-picometre cones still get a grid)
_GRID_CACHE = 3


def half_angle(na: float = DEFAULT_NA) -> float:
    """Acceptance half-angle θ_max = asin(NA) in radians (air, n0 = 1)."""
    if not 0.0 < na < 1.0:
        raise ValueError(f"numerical aperture must be in (0, 1), got {na}")
    return math.asin(na)


def footprint_area(d_m: float | np.ndarray, *, na: float = DEFAULT_NA) -> float | np.ndarray:
    """Area in m² of the cone's footprint at distance d: A = π (d tan(asin NA))²."""
    r = np.asarray(d_m, dtype=np.float64) * math.tan(half_angle(na))
    area = math.pi * r * r
    return float(area) if area.ndim == 0 else area


def cone_depth(tof_ranges_m: np.ndarray | Sequence[float], *, epsilon_m: float = DEFAULT_EPSILON_M) -> float:
    """Cone length d + ε in metres, d = max of the (three) ToF ranges (Algorithm 2, line 1)."""
    ranges = np.asarray(tof_ranges_m, dtype=np.float64)
    if ranges.size == 0 or not np.all(np.isfinite(ranges)):
        raise ValueError(f"need finite ToF ranges, got {ranges}")
    if epsilon_m < 0:
        raise ValueError(f"epsilon_m must be ≥ 0, got {epsilon_m}")
    return float(ranges.max()) + epsilon_m


def delaunay_reference(
    points: np.ndarray,
    tip: np.ndarray,
    axis: np.ndarray,
    depth: float,
    *,
    na: float = DEFAULT_NA,
    rho: int = 32,
) -> np.ndarray:
    """Indices (sorted int64) of points inside the cone by the paper's Algorithm 2.

    `cone_triangulation`, then `contains` (Delaunay.find_simplex ≥ 0) over every point, vectorised.
    """
    pts = _as_points(points)
    triangulation = cone_triangulation(tip, axis, depth, na=na, rho=rho)
    if pts.shape[0] == 0:
        return np.empty(0, dtype=np.int64)
    return np.flatnonzero(triangulation.find_simplex(pts) >= 0).astype(np.int64)


def cone_triangulation(
    tip: np.ndarray, axis: np.ndarray, depth: float, *, na: float = DEFAULT_NA, rho: int = 32
):
    """Algorithm 2, lines 2-5: sampled cone (apex + `rho` base points) → pose → convex hull → Delaunay.

    Returns a scipy.spatial.Delaunay; the ρ-gon is inscribed in the base circle, so the volume
    is (ρ / 2π)·sin(2π / ρ) of the exact cone's (0.9936 at ρ = 32).
    """
    from scipy.spatial import ConvexHull, Delaunay

    tip_v, axis_v, depth_f = _as_probe(tip, axis, depth)
    if rho < 3:
        raise ValueError(f"rho must be ≥ 3 to span a cone, got {rho}")
    r = depth_f * math.tan(half_angle(na))
    phi = 2.0 * math.pi * np.arange(rho) / rho
    local = np.vstack(
        [np.zeros(3), np.column_stack([r * np.cos(phi), r * np.sin(phi), np.full(rho, depth_f)])]
    )
    cone = local @ _frame(axis_v).T + tip_v
    hull = ConvexHull(cone)
    return Delaunay(cone[hull.vertices])


class _Grid:
    """Points bucketed into cubic cells of side `cell`, sorted by linear cell key."""

    __slots__ = ("cell", "dims", "keys", "starts", "ends", "order", "x", "y", "z")

    def __init__(self, points: np.ndarray, origin: np.ndarray, span: np.ndarray, cell: float) -> None:
        cell = max(cell, float(span.max()) / (_MAX_CELLS_PER_AXIS - 1))
        self.cell = cell
        self.dims = np.floor(span / cell).astype(np.int64) + 1
        ijk = np.floor((points - origin) / cell).astype(np.int64)
        np.clip(ijk, 0, self.dims - 1, out=ijk)
        key = self._linear(ijk)
        self.order = np.argsort(key, kind="stable")
        sorted_keys = key[self.order]
        self.keys, self.starts = np.unique(sorted_keys, return_index=True)
        self.ends = np.append(self.starts[1:], sorted_keys.size)
        # one contiguous array per coordinate: gathers from them are 3× faster than from rows
        self.x, self.y, self.z = (np.ascontiguousarray(points[self.order, k]) for k in range(3))

    def _linear(self, ijk: np.ndarray) -> np.ndarray:
        return (ijk[..., 0] * self.dims[1] + ijk[..., 1]) * self.dims[2] + ijk[..., 2]

    def ranges(self, ijk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(start, length) into the sorted point order of each cell; length 0 for empty cells."""
        key = self._linear(ijk)
        pos = np.searchsorted(self.keys, key)
        pos_c = np.minimum(pos, self.keys.size - 1)
        hit = self.keys[pos_c] == key
        starts = np.where(hit, self.starts[pos_c], 0)
        lengths = np.where(hit, self.ends[pos_c] - self.starts[pos_c], 0)
        return starts, lengths


class ConeAssociator:
    """Exact acceptance-cone queries against one cloud, built once per cloud.

    `query(tip, axis, depth)` returns the sorted int64 indices of points p with
    0 ≤ (p − tip)·axis ≤ depth and angle(p − tip, axis) ≤ asin(NA); `query_many` does the same
    for many viewpoints at once. Units: metres; `axis` is normalised here.
    """

    __slots__ = ("_points", "_na", "_cos2", "_tan", "_sin", "_origin", "_span", "_grids")

    def __init__(self, points: np.ndarray, *, na: float = DEFAULT_NA) -> None:
        self._points = _as_points(points).copy()  # grids are built lazily from it: keep it fixed
        self._points.flags.writeable = False
        theta = half_angle(na)
        self._na = float(na)
        self._cos2 = math.cos(theta) ** 2
        self._tan = math.tan(theta)
        self._sin = math.sin(theta)
        if self._points.shape[0]:
            self._origin = self._points.min(axis=0)
            self._span = self._points.max(axis=0) - self._origin
        else:
            self._origin = np.zeros(3)
            self._span = np.zeros(3)
        self._grids: dict[int, _Grid] = {}

    @property
    def points(self) -> np.ndarray:
        """The cloud, (N, 3) float64 metres (a read-only copy)."""
        return self._points

    @property
    def na(self) -> float:
        return self._na

    def footprint_area(self, d_m: float | np.ndarray) -> float | np.ndarray:
        """Footprint area in m² at distance d (π (d tan(asin NA))²)."""
        return footprint_area(d_m, na=self._na)

    def query(self, tip: np.ndarray, axis: np.ndarray, depth: float) -> np.ndarray:
        """Sorted int64 indices of the points inside one cone."""
        tip_v, axis_v, depth_f = _as_probe(tip, axis, depth)
        return self._run(tip_v[None], axis_v[None], np.array([depth_f]))[0]

    def query_many(self, tips: np.ndarray, axes: np.ndarray, depths: np.ndarray | float) -> list[np.ndarray]:
        """One sorted int64 index array per viewpoint; tips, axes (V, 3), depths (V,) or scalar."""
        tips_a = np.asarray(tips, dtype=np.float64).reshape(-1, 3)
        axes_a = np.asarray(axes, dtype=np.float64).reshape(-1, 3)
        n_views = tips_a.shape[0]
        depths_a = np.broadcast_to(np.asarray(depths, dtype=np.float64), (n_views,))
        if axes_a.shape[0] != n_views:
            raise ValueError(f"got {n_views} tips but {axes_a.shape[0]} axes")
        if not (
            np.all(np.isfinite(tips_a)) and np.all(np.isfinite(axes_a)) and np.all(np.isfinite(depths_a))
        ):
            raise ValueError("tips, axes and depths must be finite")
        if np.any(depths_a <= 0):
            raise ValueError(f"cone depths must be > 0 m, got min {depths_a.min()}")
        norms = np.linalg.norm(axes_a, axis=1)
        if np.any(norms == 0):
            raise ValueError(f"zero-length probe axis at viewpoint(s) {np.flatnonzero(norms == 0)}")
        return self._run(tips_a, axes_a / norms[:, None], depths_a)

    def _run(self, tips: np.ndarray, axes: np.ndarray, depths: np.ndarray) -> list[np.ndarray]:
        """query_many on validated input (unit axes)."""
        result = [np.empty(0, dtype=np.int64) for _ in range(tips.shape[0])]
        if self._points.shape[0] == 0 or tips.shape[0] == 0:
            return result
        radius = depths * self._tan
        levels = np.floor(np.log2(np.maximum(radius / _CELLS_PER_RADIUS, _MIN_CELL_M))).astype(np.int64)
        for level in np.unique(levels):
            views = np.flatnonzero(levels == level)
            grid = self._grid(int(level))
            for batch in self._batches(grid, views, tips, axes, depths):
                hits = self._test(grid, batch, tips, axes, depths)
                for view, indices in zip(batch.views, hits, strict=True):
                    result[view] = indices
        return result

    def _grid(self, level: int) -> _Grid:
        grid = self._grids.get(level)
        if grid is None:
            if len(self._grids) >= _GRID_CACHE:
                self._grids.pop(next(iter(self._grids)))
            grid = _Grid(self._points, self._origin, self._span, 2.0**level)
            self._grids[level] = grid
        return grid

    def _cells(
        self, grid: _Grid, views: np.ndarray, tips: np.ndarray, axes: np.ndarray, depths: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Non-empty cells that may touch each cone: (slot in `views`, start, length), by slot."""
        tip, axis, depth = tips[views], axes[views], depths[views]
        base = tip + axis * depth[:, None]
        # the base disc spans r·sqrt(1 − a_k²) along world axis k
        reach = (depth * self._tan)[:, None] * np.sqrt(np.maximum(1.0 - axis * axis, 0.0))
        lo = np.minimum(tip, base - reach)
        hi = np.maximum(tip, base + reach)
        top = grid.dims - 1
        lo_c = np.minimum(np.maximum(np.floor((lo - self._origin) / grid.cell).astype(np.int64), 0), top)
        hi_c = np.minimum(np.maximum(np.floor((hi - self._origin) / grid.cell).astype(np.int64), 0), top)
        outside = np.any((hi < self._origin) | (lo > self._origin + self._span), axis=1)
        counts = np.where(outside[:, None], 0, hi_c - lo_c + 1)
        per_view = counts.prod(axis=1)
        owner = np.repeat(np.arange(views.size), per_view)
        local = np.arange(per_view.sum()) - np.repeat(np.cumsum(per_view) - per_view, per_view)
        ny, nz = counts[owner, 1], counts[owner, 2]
        ijk = lo_c[owner] + np.column_stack([local // (ny * nz), (local // nz) % ny, local % nz])
        # every point of a cell is within δ (half its diagonal) of the cell centre q
        delta = 0.5 * math.sqrt(3.0) * grid.cell
        v = self._origin + (ijk + 0.5) * grid.cell - tip[owner]
        h = np.einsum("ij,ij->i", v, axis[owner])
        rho = np.sqrt(np.maximum(np.einsum("ij,ij->i", v, v) - h * h, 0.0))
        # may touch: q inside the cone with its apex moved back by δ / sin θ, cut at depth + δ
        keep = (h >= -delta) & (h <= depth[owner] + delta) & (rho <= (h + delta / self._sin) * self._tan)
        starts, lengths = grid.ranges(ijk[keep])
        nonempty = lengths > 0
        return owner[keep][nonempty], starts[nonempty], lengths[nonempty]

    def _batches(
        self, grid: _Grid, views: np.ndarray, tips: np.ndarray, axes: np.ndarray, depths: np.ndarray
    ):
        """Batches of whole views holding about _CANDIDATE_BUDGET candidate points each."""
        # bound the cell enumeration too: a few thousand cells per view at most
        step = max(1, (_CANDIDATE_BUDGET // 4) // 4096)
        for first in range(0, views.size, step):
            part = views[first : first + step]
            slot, starts, lengths = self._cells(grid, part, tips, axes, depths)
            if lengths.sum() <= _CANDIDATE_BUDGET:
                yield _Batch(part, slot, starts, lengths)
                continue
            cum = np.cumsum(np.bincount(slot, weights=lengths, minlength=part.size))
            begin = 0
            while begin < part.size:
                limit = (cum[begin - 1] if begin else 0) + _CANDIDATE_BUDGET
                end = max(begin + 1, int(np.searchsorted(cum, limit, side="right")))
                sel = (slot >= begin) & (slot < end)
                yield _Batch(part[begin:end], slot[sel] - begin, starts[sel], lengths[sel])
                begin = end

    def _test(
        self, grid: _Grid, batch: _Batch, tips: np.ndarray, axes: np.ndarray, depths: np.ndarray
    ) -> list[np.ndarray]:
        """Exact cone test of every candidate point, view by view (arrays stay cache-sized)."""
        cand, cand_at = _expand(batch.starts, batch.lengths, batch.slot, batch.views.size)
        x, y, z, order, cos2 = grid.x, grid.y, grid.z, grid.order, self._cos2
        out = []
        for k, view in enumerate(batch.views):
            c = cand[cand_at[k] : cand_at[k + 1]]
            (tx, ty, tz), (ax, ay, az), depth = tips[view], axes[view], depths[view]
            vx = x.take(c)
            vx -= tx
            vy = y.take(c)
            vy -= ty
            vz = z.take(c)
            vz -= tz
            h = vx * ax + vy * ay + vz * az
            vv = vx * vx + vy * vy + vz * vz
            vv *= cos2
            inside = (h >= 0.0) & (h <= depth) & (vv <= h * h)
            hits = order.take(c[inside])
            hits.sort(kind="stable")  # runs of ascending indices per cell: timsort merges them
            out.append(hits)
        return out


@dataclass(frozen=True, slots=True)
class _Batch:
    """Cells of a few whole views: `slot` is each cell's position in `views`."""

    views: np.ndarray
    slot: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray


def _expand(
    starts: np.ndarray, lengths: np.ndarray, slot: np.ndarray, n_views: int
) -> tuple[np.ndarray, np.ndarray]:
    """Point positions of the cells (start, length), and per-view bounds into them (n_views + 1,)."""
    idx = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths) + np.arange(int(lengths.sum()))
    bounds = np.zeros(n_views + 1, dtype=np.int64)
    np.cumsum(np.bincount(slot, weights=lengths, minlength=n_views).astype(np.int64), out=bounds[1:])
    return idx, bounds


def _as_points(points: np.ndarray) -> np.ndarray:
    pts = np.ascontiguousarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (N, 3) metres, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("points hold NaN/inf: drop them before association")
    return pts


def _as_probe(tip: np.ndarray, axis: np.ndarray, depth: float) -> tuple[np.ndarray, np.ndarray, float]:
    tip_v = np.asarray(tip, dtype=np.float64).reshape(3)
    axis_v = np.asarray(axis, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(axis_v))
    if not (np.all(np.isfinite(tip_v)) and math.isfinite(norm) and norm > 0):
        raise ValueError(f"need a finite tip and a non-zero axis, got tip={tip_v}, axis={axis_v}")
    depth_f = float(depth)
    if not (math.isfinite(depth_f) and depth_f > 0):
        raise ValueError(f"cone depth must be > 0 m, got {depth}")
    return tip_v, axis_v / norm, depth_f


def _frame(axis: np.ndarray) -> np.ndarray:
    """Rotation whose third column is the unit `axis` (first two complete a right-handed frame)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, axis)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(axis, x), axis])
