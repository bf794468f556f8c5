"""The physical checks on the rods of an IK solution, for a block of poses: rod-end misalignment at
both ends, rod–rod and rod–plate clearance (the geometry module docstring describes the joints).

Exact segment distances for the 15 pairs of rods would cost three IK solves, so a pair is measured
exactly only where cheap lower bounds leave it less than 2 mm clear (the clearance reported is capped
at 2 mm): a plane fixed in the base frame that separates the two horn tips' arcs over the servo window,
with the anchors' projections on it per pose; for the V pairs, whose rods come closest at the platform,
also the plane bisecting the two anchors in the platform frame. A pair with a leg that has no solution
inside the servo window is not measured (that pose is refused anyway).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from prospect_flow.kinematics.stewart.geometry import StewartGeometry
from prospect_flow.kinematics.stewart.servos import N_LEGS

__all__ = ["RodChecks", "RodConstants", "rod_checks", "rod_constants", "segment_distance"]

PAIRS = np.array(list(itertools.combinations(range(N_LEGS), 2)))  # (15, 2)
# per leg, the pairs it is in and the other leg of each: (6, 5)
LEG_PAIRS = np.array([[k for k, pair in enumerate(PAIRS) if leg in pair] for leg in range(N_LEGS)])
LEG_OTHERS = np.array([[int(sum(pair)) - leg for pair in PAIRS if leg in pair] for leg in range(N_LEGS)])
EXACT_BELOW = 2e-3  # m: rod clearances are exact below this, and reported as this above
_SLACK = 0.01  # m: a plane bound with less room than this at the neutral pose gets a second bound


@dataclass(frozen=True, slots=True, eq=False)
class RodConstants:
    """Per-geometry constants of the checks, shaped for (6, m) blocks, and the pose-linear map the IK uses.

    ``k`` (36 + 2P, 12), ``k0`` (36 + 2P, 1): the rows [A | B | l_x | l_y | l_z | l·n_h | n·A_i | n·A_j]
    = k @ [vec(R) | T] + k0 per pose, n_h the horn pins, n·A the anchors' projections on the P planes.
    Pairs are numbered plane pairs first, then those always measured (``pairs`` (15, 2)).
    """

    k: np.ndarray
    k0: np.ndarray
    cos_beta: np.ndarray  # (6, 1)
    sin_beta: np.ndarray
    base: np.ndarray  # (3, 6, 1)
    platform: np.ndarray  # (3, 6, 1)
    platform_axes: np.ndarray  # (3, 6, 1), unit
    sin_horn_limit: float
    sin_platform_limit: float
    through_only: bool  # every anchor on or above the plate plane
    pairs: np.ndarray  # (15, 2) legs
    leg_pairs: np.ndarray  # (6, 5) the pairs of each leg
    leg_others: np.ndarray  # (6, 5) the other leg of each
    n_plane: int
    tip_max_i: np.ndarray  # (P, 1) highest projection of leg i's horn-tip arc on the plane normal
    tip_min_j: np.ndarray  # (P, 1) lowest of leg j's
    bisected: np.ndarray  # (V,) plane pairs closest at both anchors at the neutral pose
    bisector: np.ndarray  # (3, V, 1) unit p_j − p_i, platform frame
    anchor_distance: np.ndarray  # (V, 1) |p_j − p_i|


@dataclass(frozen=True, slots=True)
class RodChecks:
    """Results for a block of m poses: misalignment sines and plate clearance (m), (6, m) each; the rod
    clearances under EXACT_BELOW, sparse: legs and poses (k,), the clearance (m) and the leg 1..6 nearest."""

    horn_sin: np.ndarray
    platform_sin: np.ndarray
    plate_clearance: np.ndarray
    rod_legs: np.ndarray
    rod_cols: np.ndarray
    rod_clearance: np.ndarray
    rod_nearest: np.ndarray


def segment_distance(
    p1: tuple[np.ndarray, ...],
    d1: tuple[np.ndarray, ...],
    p2: tuple[np.ndarray, ...],
    d2: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance between segments p1 + s·d1 and p2 + t·d2 (s, t in [0, 1]), and the closest s, t.

    Components as tuples of equal-shape arrays. Ericson, Real-Time Collision Detection §5.1.9;
    parallel segments take s = 0 or 1, which the clamps then fix up.
    """
    r = [a - b for a, b in zip(p1, p2, strict=True)]
    aa = sum(x * x for x in d1)
    ee = sum(x * x for x in d2)
    bb = sum(x * y for x, y in zip(d1, d2, strict=True))
    cc = sum(x * y for x, y in zip(d1, r, strict=True))
    ff = sum(x * y for x, y in zip(d2, r, strict=True))
    s = np.clip((bb * ff - cc * ee) / np.maximum(aa * ee - bb * bb, 1e-300), 0.0, 1.0)
    t = np.clip((bb * s + ff) / np.maximum(ee, 1e-300), 0.0, 1.0)
    s = np.clip((bb * t - cc) / np.maximum(aa, 1e-300), 0.0, 1.0)
    gap = [x + s * y - t * z for x, y, z in zip(r, d1, d2, strict=True)]
    return np.sqrt(sum(x * x for x in gap)), s, t


def segment_disk_distance(q0: np.ndarray, q1: np.ndarray, radius: float) -> np.ndarray:
    """Distance (k,) of segments q0-q1 (k, 3) from the disk of ``radius`` at z = 0 around the z axis.

    The distance to a convex set is convex along a segment: golden-section search to 1e-9 of its length.
    """

    def distance(s: np.ndarray) -> np.ndarray:
        q = q0 + s[:, None] * (q1 - q0)
        return np.hypot(np.maximum(np.hypot(q[:, 0], q[:, 1]) - radius, 0.0), q[:, 2])

    inv_phi = (math.sqrt(5.0) - 1.0) / 2.0
    lo, hi = np.zeros(len(q0)), np.ones(len(q0))
    for _ in range(44):  # 0.618^44 < 1e-9
        m1, m2 = hi - inv_phi * (hi - lo), lo + inv_phi * (hi - lo)
        left = distance(m1) < distance(m2)
        hi = np.where(left, m2, hi)
        lo = np.where(left, lo, m1)
    ends = np.minimum(distance(np.zeros(len(q0))), distance(np.ones(len(q0))))
    return np.minimum(ends, distance((lo + hi) / 2.0))


def _arc_extent(g: StewartGeometry, leg: int, n: np.ndarray) -> tuple[float, float]:
    """Lowest and highest projection on ``n`` of the leg's horn tip over the servo window."""
    beta = g.beta[leg]
    q = n[0] * math.cos(beta) + n[1] * math.sin(beta)
    # n·tip = n·b + l_h (q cos α + n_z sin α): extremes at the window's ends or where the derivative is 0
    phase = math.atan2(n[2], q)
    alphas = [g.servo_min, g.servo_max]
    alphas += [a for k in range(-3, 4) if g.servo_min < (a := phase + k * math.pi) < g.servo_max]
    values = [n @ g.base_anchors[leg] + g.horn_length * (q * math.cos(a) + n[2] * math.sin(a)) for a in alphas]
    return min(values), max(values)


@functools.lru_cache(maxsize=16)  # geometries are immutable; hashed by identity
def rod_constants(g: StewartGeometry) -> RodConstants:
    """The constants of ``g``'s checks; the separating planes are chosen at the neutral pose."""
    cb, sb = np.cos(g.beta), np.sin(g.beta)
    # l_i = T + R·p_i − b_i (eqs. 3-4) as [vec(R) | T] @ lin + const, per component
    lin = np.zeros((12, 3, N_LEGS))
    for row in range(3):
        for col in range(3):
            lin[3 * row + col, row] = g.platform_anchors[:, col]
        lin[9 + row, row] = 1.0
    const = -g.base_anchors.T
    two_lh = 2.0 * g.horn_length
    # A_i = 2 l_h l_z and B_i = 2 l_h (cos β_i l_x + sin β_i l_y) (eqs. 6-7); the horn pin (−sin β, cos β, 0)
    columns = [two_lh * lin[:, 2], two_lh * (cb * lin[:, 0] + sb * lin[:, 1]), lin.reshape(12, -1)]
    offsets = [two_lh * const[2], two_lh * (cb * const[0] + sb * const[1]), const.reshape(-1)]
    columns.append(cb * lin[:, 1] - sb * lin[:, 0])
    offsets.append(cb * const[1] - sb * const[0])

    # The rods at the neutral pose (horns horizontal) choose the planes.
    tips0 = g.base_anchors + g.horn_length * np.stack([cb, sb, np.zeros(N_LEGS)], axis=-1)
    anchors0 = g.platform_anchors + (0.0, 0.0, g.neutral_height)
    rods0 = anchors0 - tips0
    middles = tips0 + rods0 / 2.0
    i, j = PAIRS[:, 0], PAIRS[:, 1]
    _, s0, t0 = segment_distance(*(tuple(x.T) for x in (tips0[i], rods0[i], tips0[j], rods0[j])))
    closest_i = tips0[i] + s0[:, None] * rods0[i]
    closest_j = tips0[j] + t0[:, None] * rods0[j]

    need = 2.0 * g.rod_radius + EXACT_BELOW
    planes, others = [], []
    for k, (a, b) in enumerate(PAIRS):
        best = None
        for n in (closest_j[k] - closest_i[k], g.base_anchors[b] - g.base_anchors[a], middles[b] - middles[a]):
            norm = np.linalg.norm(n)
            if norm < 1e-12:
                continue
            n = n / norm
            hi_a, lo_b = _arc_extent(g, a, n)[1], _arc_extent(g, b, n)[0]
            score = min(lo_b, n @ anchors0[b]) - max(hi_a, n @ anchors0[a])
            if lo_b - hi_a >= need and (best is None or score > best[0]):
                best = (score, k, n, hi_a, lo_b)
        if best is not None and best[0] >= need:
            planes.append(best[1:])
        else:
            others.append(k)
    order = [plane[0] for plane in planes] + others
    # n·A_i = n·(l_i + b_i): linear in the pose, no constant (the b_i cancel)
    for side in (0, 1):
        for k, n, _, _ in planes:
            columns.append((lin[:, :, PAIRS[k, side]] @ n)[:, None])
            offsets.append(np.zeros(1))
    # pairs closest at both anchors whose plane leaves little room: the V pairs
    bisected = [
        row
        for row, (k, n, hi_a, lo_b) in enumerate(planes)
        if s0[k] >= 1.0 - 1e-9 and t0[k] >= 1.0 - 1e-9
        and min(lo_b, n @ anchors0[PAIRS[k, 1]]) - max(hi_a, n @ anchors0[PAIRS[k, 0]]) < need + _SLACK
    ]
    legs = PAIRS[[planes[row][0] for row in bisected]].reshape(-1, 2)
    spacing = g.platform_anchors[legs[:, 1]] - g.platform_anchors[legs[:, 0]]
    distance = np.linalg.norm(spacing, axis=-1)
    axes = g.platform_joint_axes / np.linalg.norm(g.platform_joint_axes, axis=-1, keepdims=True)
    return RodConstants(
        k=np.ascontiguousarray(np.concatenate(columns, axis=1).T),
        k0=np.concatenate(offsets)[:, None],
        cos_beta=cb[:, None],
        sin_beta=sb[:, None],
        base=g.base_anchors.T[:, :, None].copy(),
        platform=g.platform_anchors.T[:, :, None].copy(),
        platform_axes=axes.T[:, :, None].copy(),
        sin_horn_limit=math.sin(g.horn_joint_max_misalignment),
        sin_platform_limit=math.sin(g.platform_joint_max_misalignment),
        through_only=bool(np.all(g.platform_anchors[:, 2] >= 0.0)),
        pairs=PAIRS[order],
        leg_pairs=np.argsort(order)[LEG_PAIRS],
        leg_others=LEG_OTHERS,
        n_plane=len(planes),
        tip_max_i=np.array([plane[2] for plane in planes]).reshape(-1, 1),
        tip_min_j=np.array([plane[3] for plane in planes]).reshape(-1, 1),
        bisected=np.array(bisected, dtype=np.intp),
        bisector=(spacing / distance[:, None]).T[:, :, None].copy(),
        anchor_distance=distance[:, None],
    )


def rod_checks(
    g: StewartGeometry,
    c: RodConstants,
    rot: np.ndarray,
    lin: np.ndarray,
    sin_num: np.ndarray,
    cos_num: np.ndarray,
    alpha: np.ndarray,
    solvable: np.ndarray,
) -> RodChecks:
    """The checks for a block of m poses: ``rot`` (9, m) = vec(R) per pose, ``lin`` = k @ [vec(R) | T] + k0,
    α's sine and cosine up to one positive factor (eq. 5's atan2 arguments), α and whether the leg has
    a solution, (6, m) each."""
    la = g.rod_length
    scale = np.sqrt(sin_num * sin_num + cos_num * cos_num)
    np.maximum(scale, 1e-300, out=scale)
    np.divide(g.horn_length, scale, out=scale)
    hx = cos_num * scale  # l_h cos α, then the horn vector
    hz = sin_num * scale
    hy = hx * c.sin_beta
    hx *= c.cos_beta
    ux, uy, uz = lin[12:18] - hx, lin[18:24] - hy, lin[24:30] - hz  # rod, horn tip to P_i; l_a long if valid
    horn_sin = np.abs(lin[30:36])  # u·n_h = l·n_h: the horn vector is normal to its pin
    horn_sin *= 1.0 / la
    w = np.empty((3, N_LEGS, rot.shape[1]))  # the rod in the platform frame, Rᵀu
    for k in range(3):
        np.multiply(ux, rot[k], out=w[k])
        w[k] += uy * rot[3 + k]
        w[k] += uz * rot[6 + k]
    ax = c.platform_axes
    platform_sin = w[0] * ax[0]
    platform_sin += w[1] * ax[1]
    platform_sin += w[2] * ax[2]
    np.abs(platform_sin, out=platform_sin)
    platform_sin *= 1.0 / la
    plate = _plate_clearance(g, c, w)
    rods = _rod_clearance(g, c, lin, w, (hx, hy, hz), (ux, uy, uz), alpha, solvable)
    return RodChecks(horn_sin, platform_sin, plate, *rods)


def _plate_clearance(g: StewartGeometry, c: RodConstants, w: np.ndarray) -> np.ndarray:
    """Clearance (6, m) of each rod from the plate, a disk of ``g.plate_radius`` in the platform z = 0 plane.

    A rod rising from below through the plane at c, |c| from the axis: inside the plate, how far inside
    (times the cosine of its angle to the plane normal, in the plane normal to the edge) less the rod
    radius, negative; outside, its distance from the half-plane beyond the tangent to the edge nearest c
    (a lower bound on that from the plate) less the rod radius. Any other rod: its distance from the disk.
    """
    px, py, pz = c.platform
    wx, wy, wz = w
    through = wz > pz  # the horn tip below the plane
    if not c.through_only:
        through &= pz >= 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        back = pz / wz  # from P_i back to the plane, along the rod
        cx = px - back * wx
        cy = py - back * wy
        radius = np.sqrt(cx * cx + cy * cy)
        radial = wx * cx
        radial += wy * cy
        radial /= radius  # the rod's component along c
        cosine = radial * radial
        cosine += wz * wz
        np.sqrt(cosine, out=cosine)
        np.divide(wz, cosine, out=cosine)
        out = radius - g.plate_radius
        out *= cosine  # the distance of the rod's line from the edge's tangent, signed
        out -= g.rod_radius
    # Outside the plate, the line's closest point to the tangent may lie beyond the rod's ends.
    suspect = out < 0.0
    if np.any(suspect):
        suspect &= through & (radius > g.plate_radius)
        la = g.rod_length
        edge = radius[suspect] - g.plate_radius
        d_r, d_z = radial[suspect] / la, wz[suspect] / la
        at_anchor = back[suspect] * la  # along the rod from c
        s = np.clip(-edge * d_r / (d_r * d_r + d_z * d_z), at_anchor - la, at_anchor)
        out[suspect] = np.hypot(np.maximum(edge + s * d_r, 0.0), s * d_z) - g.rod_radius
    if not np.all(through):
        other = ~through
        legs = np.nonzero(other)[0]
        anchor = c.platform[:, legs, 0].T
        tip = anchor - np.stack([wx[other], wy[other], wz[other]], axis=-1)
        out[other] = segment_disk_distance(tip, anchor, g.plate_radius) - g.rod_radius
    return out


def _rod_clearance(
    g: StewartGeometry,
    c: RodConstants,
    lin: np.ndarray,
    w: np.ndarray,
    horns: tuple[np.ndarray, np.ndarray, np.ndarray],
    rods: tuple[np.ndarray, np.ndarray, np.ndarray],
    alpha: np.ndarray,
    solvable: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The legs and poses (k,) whose rod comes within EXACT_BELOW of another, that clearance (m) and
    the other leg 1..6; a pair with a leg that has no solution inside the servo window is not measured."""
    m = lin.shape[1]
    p = c.n_plane
    need = 2.0 * g.rod_radius + EXACT_BELOW
    found_i, found_j, found_cols, found_dist = [], [], [], []

    def measure(legs_i: np.ndarray, legs_j: np.ndarray, cols: np.ndarray) -> None:
        """Measure the rods of legs i and j at the poses ``cols`` (k,) exactly, keeping the near ones."""
        keep = np.ones(len(cols), dtype=bool)
        for legs in (legs_i, legs_j):
            a = alpha[legs, cols]
            keep &= solvable[legs, cols] & (a >= g.servo_min) & (a <= g.servo_max)
        legs_i, legs_j, cols = legs_i[keep], legs_j[keep], cols[keep]
        ends = [
            (tuple(c.base[k, legs, 0] + horns[k][legs, cols] for k in range(3)), tuple(u[legs, cols] for u in rods))
            for legs in (legs_i, legs_j)
        ]
        dist = segment_distance(*ends[0], *ends[1])[0]
        near = dist < need
        found_i.append(legs_i[near])
        found_j.append(legs_j[near])
        found_cols.append(cols[near])
        found_dist.append(dist[near])

    if p:
        bound = np.minimum(c.tip_min_j, lin[36 + p : 36 + 2 * p])
        bound -= np.maximum(c.tip_max_i, lin[36 : 36 + p])
        if len(c.bisected):
            # the anchors' bisecting plane bounds the distance by their spacing, less how far each rod
            # leans over it (exact when neither does)
            legs_i, legs_j = c.pairs[c.bisected, 0], c.pairs[c.bisected, 1]
            n = c.bisector
            lean_i = w[0, legs_i] * n[0] + w[1, legs_i] * n[1] + w[2, legs_i] * n[2]
            lean_j = w[0, legs_j] * n[0] + w[1, legs_j] * n[1] + w[2, legs_j] * n[2]
            spacing = c.anchor_distance - np.maximum(lean_j, 0.0) - np.maximum(-lean_i, 0.0)
            bound[c.bisected] = np.maximum(bound[c.bisected], spacing)
        near = bound < need
        if np.any(near):
            ks, cols = np.nonzero(near)
            measure(c.pairs[ks, 0], c.pairs[ks, 1], cols)
    for k in range(p, len(c.pairs)):  # no plane bounds these: measure every pose
        measure(np.full(m, c.pairs[k, 0]), np.full(m, c.pairs[k, 1]), np.arange(m))
    if not found_i:
        empty = np.empty(0, dtype=np.intp)
        return empty, empty, np.empty(0), empty
    legs_i, legs_j = np.concatenate(found_i), np.concatenate(found_j)
    cols, dist = np.concatenate(found_cols), np.concatenate(found_dist)
    legs, others = np.concatenate([legs_i, legs_j]), np.concatenate([legs_j, legs_i])
    cols, gap = np.concatenate([cols, cols]), np.concatenate([dist, dist]) - 2.0 * g.rod_radius
    # the nearest rod of each leg and pose: sorted by leg, pose, gap, the first of each
    order = np.lexsort((gap, cols, legs))
    legs, others, cols, gap = legs[order], others[order], cols[order], gap[order]
    first = np.ones(len(legs), dtype=bool)
    first[1:] = (legs[1:] != legs[:-1]) | (cols[1:] != cols[:-1])
    return legs[first], cols[first], gap[first], others[first] + 1
