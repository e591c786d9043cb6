"""2-D shapes of projected people: tapered limb polygons and shirt-pattern quads.

Inputs are the projections of render_people_parts.build_points: ``uv`` [n, K, 2] and
``ppm`` [n, K] (pixels per metre at each point's depth), so widths are exact per depth.
"""

from __future__ import annotations

import numpy as np

from escort_robot.world.render_people_parts import Bodies, P

_LEGS = [[P.HIP_L, P.KNEE_L, P.ANKLE_L], [P.HIP_R, P.KNEE_R, P.ANKLE_R]]
_ARMS = [[P.SH_L, P.ELB_L, P.WR_L], [P.SH_R, P.ELB_R, P.WR_R]]
# Legs, arms, shorts (on the legs), sleeves (on the arms), straps, suitcase handle.
_CHAIN_IDX = np.array([*_LEGS, *_ARMS, *_LEGS, *_ARMS, P.STRAP_L, P.STRAP_R, P.HANDLE])
# Half widths (m, at H = 1.7 m, build 1) at the three points of each chain.
_LEG_W = np.array([0.075, 0.05, 0.036])
_ARM_W = np.array([0.05, 0.04, 0.028])
# Chain rows of chain_polys, in this order.
LEG_L, LEG_R, ARM_L, ARM_R, SHORTS_L, SHORTS_R, SLEEVE_L, SLEEVE_R, STRAP_L, STRAP_R, HANDLE = (
    range(11)
)


def chain_polys(uv: np.ndarray, ppm: np.ndarray, b: Bodies) -> np.ndarray:
    """[n, 11, 6, 2] tapered polygons of all chains (legs, arms, shorts, sleeves, straps...)."""
    p = uv[:, _CHAIN_IDX]  # [n, 11, 3, 2]
    r = ppm[:, _CHAIN_IDX]  # [n, 11, 3]
    s = (b.height / 1.7)[:, None]
    bld = b.build[:, None]
    leg = _LEG_W[None, :] * np.concatenate([bld, np.sqrt(bld), np.ones_like(bld)], axis=1) * s
    arm = _ARM_W[None, :] * np.concatenate([bld, bld, np.ones_like(bld)], axis=1) * s
    widths = np.stack(
        [leg, leg, arm, arm, leg, leg, arm, arm]
        + [np.full_like(leg, 0.02)] * 2
        + [np.full_like(leg, 0.012)],
        axis=1,
    )
    r = r * widths
    # Shorts and sleeves cover the upper part of their limb, a little wider than it.
    for c, (f1, f2) in (
        (SHORTS_L, (0.4, 0.72)),
        (SHORTS_R, (0.4, 0.72)),
        (SLEEVE_L, (0.35, 0.55)),
        (SLEEVE_R, (0.35, 0.55)),
    ):
        p0, p1 = p[:, c, 0].copy(), p[:, c, 1].copy()
        p[:, c, 1], p[:, c, 2] = p0 + f1 * (p1 - p0), p0 + f2 * (p1 - p0)
        r0, r1 = r[:, c, 0].copy(), r[:, c, 1].copy()
        r[:, c, 0], r[:, c, 1], r[:, c, 2] = (
            1.18 * r0,
            1.18 * (r0 + f1 * (r1 - r0)),
            1.18 * (r0 + f2 * (r1 - r0)),
        )
    n = len(p)
    return _tapered(p.reshape(-1, 3, 2), r.reshape(-1, 3)).reshape(n, -1, 6, 2)


def _tapered(p: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Polygons around polylines: p [m, 3, 2] points, r [m, 3] half widths -> [m, 6, 2]."""

    def normal(d: np.ndarray) -> np.ndarray:
        n = np.linalg.norm(d, axis=1, keepdims=True)
        u = np.where(n > 1e-6, d / np.maximum(n, 1e-9), np.array([0.0, 1.0]))
        return np.stack([-u[:, 1], u[:, 0]], axis=1)

    n1, n2 = normal(p[:, 1] - p[:, 0]), normal(p[:, 2] - p[:, 1])
    nm = n1 + n2
    nn = np.linalg.norm(nm, axis=1, keepdims=True)
    nm = np.where(nn > 1e-6, nm / np.maximum(nn, 1e-9), n1)
    miter = 1.0 / np.maximum(0.4, (nm * n1).sum(axis=1, keepdims=True))
    out = np.empty((len(p), 6, 2))
    out[:, 0] = p[:, 0] + n1 * r[:, 0:1]
    out[:, 1] = p[:, 1] + nm * r[:, 1:2] * miter
    out[:, 2] = p[:, 2] + n2 * r[:, 2:3]
    out[:, 3] = p[:, 2] - n2 * r[:, 2:3]
    out[:, 4] = p[:, 1] - nm * r[:, 1:2] * miter
    out[:, 5] = p[:, 0] - n1 * r[:, 0:1]
    return out


def _edge_weights(t: float, left: bool) -> np.ndarray:
    """Weights over the 6 torso points of the point at height fraction t on one edge."""
    tw = 0.55  # the waist's fraction of the torso height
    top, waist, hip = (0, 5, 4) if left else (1, 2, 3)
    w = np.zeros(6)
    if t <= tw:
        w[top], w[waist] = 1 - t / tw, t / tw
    else:
        f = (t - tw) / (1 - tw)
        w[waist], w[hip] = 1 - f, f
    return w


def _quad_weights(t0: float, t1: float, s0: float, s1: float) -> np.ndarray:
    """[4, 6]: a quad between heights t0..t1 and across-fractions s0..s1 of the torso."""
    l0, l1 = _edge_weights(t0, True), _edge_weights(t1, True)
    r0, r1 = _edge_weights(t0, False), _edge_weights(t1, False)
    return np.stack(
        [l0 + (r0 - l0) * s0, l0 + (r0 - l0) * s1, l1 + (r1 - l1) * s1, l1 + (r1 - l1) * s0]
    )


_CELLS = [(i, j) for i in range(4) for j in range(3) if (i + j) % 2 == 0]
# Each pattern's quads as fixed linear combinations of the torso's 6 points: [q, 4, 6].
_PATTERN_WEIGHTS = {
    "stripes": np.stack([_quad_weights((k + 0.3) / 4, (k + 0.75) / 4, 0.0, 1.0) for k in range(4)]),
    "checks": np.stack([_quad_weights(i / 4, (i + 1) / 4, j / 3, (j + 1) / 3) for i, j in _CELLS]),
    "yoke": _quad_weights(0.0, 0.38, 0.0, 1.0)[None],
    "logo": _quad_weights(0.16, 0.36, 0.36, 0.64)[None],
}


def pattern_quads(uv: np.ndarray, wanted: set[str]) -> dict[str, np.ndarray]:
    """Quads [n, q, 4, 2] on every torso for the ``wanted`` of stripes, checks, yoke, logo."""
    torso = uv[:, P.TORSO]  # [n, 6, 2]
    return {
        name: np.ascontiguousarray(np.einsum("qck,nkd->nqcd", _PATTERN_WEIGHTS[name], torso))
        for name in wanted
    }
