"""Compiled exact-cone kernel (numba) over the voxel grid of `association._Grid`.

Each point of a candidate cell is tested with the float arithmetic of the numpy reference
(`ConeAssociator._test`), so both kernels return the same indices. Two shortcuts keep that true:
the candidate cells are a superset of the reference's (whole runs of cells along a grid row, with a
margin far above rounding), and the points of a cell deep inside the cone (its centre inside the
cone shrunk by the cell's half-diagonal and that margin) are taken without a test: the reference
accepts every one of them.

Importing this module compiles `cone_hits` (its helpers are compiled into it), or loads it from
numba's cache: `__pycache__` beside this file, else NUMBA_CACHE_DIR or the user's cache directory.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

__all__ = ["cone_hits"]

_RADIX_BITS = 12  # bits per radix pass, at most: 4096 counters; three passes cover 2**31 points
_SMALL_SORT = 48  # below this many hits an insertion sort beats the radix passes
_MARGIN_CELL = 1e-6  # margin of the deep-inside test: this fraction of a cell ...
_MARGIN_COORD = 1e-12  # ... plus this fraction of the coordinates' size (rounding is ~1e-16 of it)


@njit(nogil=True)
def _cell_index(coord, origin, cell, n):
    return min(max(int(math.floor((coord - origin) / cell)), 0), n - 1)


@njit(nogil=True)
def _grow(a, used, need):
    """A copy of a[:used] in an array of at least `need` elements and twice a's size."""
    bigger = np.empty(max(need, 2 * a.size), dtype=np.int64)
    for m in range(used):
        bigger[m] = a[m]
    return bigger


@njit(nogil=True)
def _search(keys, lo, hi, key, right):
    """First position in keys[lo:hi] (sorted) whose value is >= key (> key if `right`)."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if keys[mid] < key or (right and keys[mid] == key):
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(nogil=True)
def _test(x, y, z, order, work, m, p0, p1, flags, tx, ty, tz, ax, ay, az, depth, cos2):
    """Append to work[m:] the order[p] of points p0 <= p < p1 inside the cone; the new m.

    The arithmetic of ConeAssociator._test, operation for operation (no FMA: numba keeps IEEE
    semantics without fastmath).
    """
    for p in range(p0, p1):
        vx = x[p] - tx
        vy = y[p] - ty
        vz = z[p] - tz
        h = vx * ax + vy * ay + vz * az
        vv = vx * vx + vy * vy + vz * vz
        vv *= cos2
        flags[p - p0] = (h >= 0.0) & (h <= depth) & (vv <= h * h)
    for p in range(p0, p1):
        work[m] = order[p]
        m += flags[p - p0]
    return m


@njit(nogil=True)
def _scatter(src, n, dst, at, counts, shift, mask):
    """One stable radix pass: src[:n] into dst[at:at + n] by digit (src >> shift) & mask."""
    for m in range(n):
        v = src[m]
        d = (v >> shift) & mask
        dst[at + counts[d]] = v
        counts[d] += 1


@njit(nogil=True)
def _sort(work, n, scratch, out, at, counts, n_bits):
    """out[at:at + n] = sorted work[:n] (int32 values in [0, 2**n_bits)): LSD radix in up to three
    passes, every pass's histogram from one read; work is overwritten."""
    if n < _SMALL_SORT:  # insertion sort
        for m in range(1, n):
            v = work[m]
            q = m - 1
            while q >= 0 and work[q] > v:
                work[q + 1] = work[q]
                q -= 1
            work[q + 1] = v
        for m in range(n):
            out[at + m] = work[m]
        return
    passes = (n_bits + _RADIX_BITS - 1) // _RADIX_BITS
    width = (n_bits + passes - 1) // passes
    mask = (1 << width) - 1
    c0, c1, c2 = counts[0], counts[1], counts[2]
    for d in range(mask + 1):
        c0[d] = 0
        c1[d] = 0
        c2[d] = 0
    if passes == 1:
        for m in range(n):
            c0[work[m] & mask] += 1
    elif passes == 2:
        for m in range(n):
            v = work[m]
            c0[v & mask] += 1
            c1[(v >> width) & mask] += 1
    else:
        for m in range(n):
            v = work[m]
            c0[v & mask] += 1
            c1[(v >> width) & mask] += 1
            c2[(v >> (2 * width)) & mask] += 1
    t0, t1, t2 = 0, 0, 0
    for d in range(mask + 1):
        a, b, c = c0[d], c1[d], c2[d]
        c0[d], c1[d], c2[d] = t0, t1, t2
        t0 += a
        t1 += b
        t2 += c
    if passes == 1:
        _scatter(work, n, out, at, c0, 0, mask)
    elif passes == 2:
        # scatter only into memory just touched (random writes to cold lines cost ~2x), the cold
        # `out` filled in order
        for m in range(n):
            scratch[m] = 0
        _scatter(work, n, scratch, 0, c0, 0, mask)
        _scatter(scratch, n, work, 0, c1, width, mask)
        for m in range(n):
            out[at + m] = work[m]
    else:
        _scatter(work, n, scratch, 0, c0, 0, mask)
        _scatter(scratch, n, work, 0, c1, width, mask)
        _scatter(work, n, out, at, c2, 2 * width, mask)


_F1, _I1 = (types.Array(t, 1, "C", readonly=True) for t in (types.float64, types.int64))  # inputs: read only
_F2, _I2 = (types.Array(t, 2, "C", readonly=True) for t in (types.float64, types.int64))
_OUT = types.Array(types.int64, 1, "C")
_SIGNATURE = types.Tuple((_OUT, _OUT))(_F2, _I1, _I2, _I1, _I1, types.float64, _F1, _F2, _I1)


@njit(_SIGNATURE, cache=True, nogil=True)
def cone_hits(xyz, order, cells, rows, dims, cell, consts, probes, views):
    """Points inside the cones probes[views] (rows: tip, unit axis, depth): (hits, bounds).

    hits[bounds[k]:bounds[k + 1]] are the sorted original indices inside cone views[k]; `hits` may
    run on past bounds[-1] (a growing buffer). `xyz` (3, N), `order`, `cells` (3, K: key, first
    point, end point), `rows` (may be empty: no row index), `dims` and `cell` are the grid's;
    `consts` = the cloud's box (lower, upper corner), tan θ, sin θ, cos² θ. Fewer than 2**31
    points (the per-view work buffers are int32).
    """
    x, y, z = xyz[0], xyz[1], xyz[2]
    keys, starts, ends = cells[0], cells[1], cells[2]
    origin, upper = consts[0:3], consts[3:6]
    tan, sin, cos2 = consts[6], consts[7], consts[8]
    n_views = views.size
    bounds = np.zeros(n_views + 1, dtype=np.int64)
    out = np.empty(1024, dtype=np.int64)
    work = np.empty(1024, dtype=np.int32)  # one view's hits, then the radix passes' ping-pong pair
    scratch = np.empty(1024, dtype=np.int32)
    flags = np.empty(1024, dtype=np.uint8)
    runs = np.empty(3 * 64, dtype=np.int64)  # (first point, end point, 1 if deep inside) per run
    counts = np.empty((3, 1 << _RADIX_BITS), dtype=np.int32)  # the radix passes' histograms
    n_bits = 1
    while (1 << n_bits) < order.size:
        n_bits += 1
    ni, nj, nk = dims[0], dims[1], dims[2]
    delta = 0.5 * math.sqrt(3.0) * cell  # every point of a cell is within δ of its centre
    box = abs(origin[0]) + abs(origin[1]) + abs(origin[2]) + abs(upper[0]) + abs(upper[1]) + abs(upper[2])
    n = 0
    for slot in range(n_views):
        v = views[slot]
        tx, ty, tz = probes[v, 0], probes[v, 1], probes[v, 2]
        ax, ay, az = probes[v, 3], probes[v, 4], probes[v, 5]
        depth = probes[v, 6]
        bounds[slot + 1] = n
        # δ plus a margin far above rounding: the cells kept are a superset of the reference's, and a
        # ball of this radius around a deep-inside cell's centre is inside the cone
        margin = _MARGIN_CELL * cell + _MARGIN_COORD * (abs(tx) + abs(ty) + abs(tz) + box + depth)
        reach = delta + margin
        shift = reach / sin  # the apex moved along the axis by this: the cone grown or shrunk by reach
        radius = depth * tan
        bx, by, bz = tx + ax * depth, ty + ay * depth, tz + az * depth
        # the base disc spans r·sqrt(1 − a_k²) along world axis k
        rx = radius * math.sqrt(max(1.0 - ax * ax, 0.0)) + margin
        ry = radius * math.sqrt(max(1.0 - ay * ay, 0.0)) + margin
        rz = radius * math.sqrt(max(1.0 - az * az, 0.0)) + margin
        lox, hix = min(tx - margin, bx - rx), max(tx + margin, bx + rx)
        loy, hiy = min(ty - margin, by - ry), max(ty + margin, by + ry)
        loz, hiz = min(tz - margin, bz - rz), max(tz + margin, bz + rz)
        if (hix < origin[0] or hiy < origin[1] or hiz < origin[2]
                or lox > upper[0] or loy > upper[1] or loz > upper[2]):
            continue
        i0, i1 = _cell_index(lox, origin[0], cell, ni), _cell_index(hix, origin[0], cell, ni)
        j0, j1 = _cell_index(loy, origin[1], cell, nj), _cell_index(hiy, origin[1], cell, nj)
        k0, k1 = _cell_index(loz, origin[2], cell, nk), _cell_index(hiz, origin[2], cell, nk)
        n_runs = 0
        total = 0
        for i in range(i0, i1 + 1):
            qx = origin[0] + (i + 0.5) * cell - tx
            for j in range(j0, j1 + 1):
                row = (i * nj + j) * nk
                lo, hi = 0, keys.size
                ka, kb = k0, k1
                if rows.size:
                    lo, hi = rows[i * nj + j], rows[i * nj + j + 1]
                    if lo == hi:
                        continue
                    ka, kb = max(k0, keys[lo] - row), min(k1, keys[hi - 1] - row)  # the row's filled k
                qy = origin[1] + (j + 0.5) * cell - ty
                # along a row the cells that may touch the cone, and those deep inside, are each one
                # run of k (both regions are convex)
                k_first, k_last, d_first, d_last = -1, -1, -1, -1
                for k in range(ka, kb + 1):
                    qz = origin[2] + (k + 0.5) * cell - tz
                    h = qx * ax + qy * ay + qz * az
                    rho = math.sqrt(max(qx * qx + qy * qy + qz * qz - h * h, 0.0))
                    # may touch: q inside the cone with its apex moved back by reach / sin θ, cut at
                    # depth + reach
                    if h >= -reach and h <= depth + reach and rho <= (h + shift) * tan:
                        if k_first < 0:
                            k_first = k
                        k_last = k
                        # deep inside: q inside the cone with its apex moved forward, cut short
                        if h >= reach and h <= depth - reach and rho <= (h - shift) * tan:
                            if d_first < 0:
                                d_first = k
                            d_last = k
                if k_first < 0:
                    continue
                c_lo = _search(keys, lo, hi, row + k_first, False)
                c_hi = _search(keys, c_lo, hi, row + k_last, True)
                if c_hi <= c_lo:
                    continue
                if 3 * n_runs + 9 > runs.size:
                    runs = _grow(runs, 3 * n_runs, 3 * n_runs + 9)
                if d_first < 0:
                    cuts = (c_lo, c_lo, c_lo, c_hi)
                else:
                    d_lo = _search(keys, c_lo, c_hi, row + d_first, False)
                    d_hi = _search(keys, d_lo, c_hi, row + d_last, True)
                    cuts = (c_lo, d_lo, d_hi, c_hi)
                for part in range(3):
                    a, b = cuts[part], cuts[part + 1]
                    if b > a:
                        runs[3 * n_runs] = starts[a]
                        runs[3 * n_runs + 1] = ends[b - 1]  # the run's cells are consecutive in the sort
                        runs[3 * n_runs + 2] = part == 1
                        total += ends[b - 1] - starts[a]
                        n_runs += 1
        if total > work.size:
            work = np.empty(max(total, 2 * work.size), dtype=np.int32)
            scratch = np.empty(work.size, dtype=np.int32)
        m = 0
        for r in range(n_runs):
            p0, p1 = runs[3 * r], runs[3 * r + 1]
            if runs[3 * r + 2]:
                for p in range(p0, p1):
                    work[m] = order[p]
                    m += 1
                continue
            if p1 - p0 > flags.size:
                flags = np.empty(2 * (p1 - p0), dtype=np.uint8)
            m = _test(x, y, z, order, work, m, p0, p1, flags, tx, ty, tz, ax, ay, az, depth, cos2)
        if n + m > out.size:  # room for the views left at the mean so far, plus a tenth
            out = _grow(out, n, n + m + (n + m) * (n_views - slot - 1) * 11 // (10 * (slot + 1)))
        _sort(work, m, scratch, out, n, counts, n_bits)
        n += m
        bounds[slot + 1] = n
    return out, bounds
