"""Fused EWA projection for the ``cpu`` renderer: numba forward and hand-written backward (float32).

The same mathematics as :func:`gaussedit.render.projection.project_gaussians` (gsplat 1.5's
``fully_fused_projection`` in classic mode), evaluated per (camera, Gaussian) pair in one pass instead of ~100
torch kernels. The backward pass is the chain rule written out: inverse 2x2 -> EWA Jacobian (with the 1.3x FOV
clamp) -> world-to-camera -> covariance ``R S S^T R^T`` -> quaternion normalisation. Gradients with respect to
the cameras are not computed here: the renderer falls back to the torch projection when viewmats or Ks
require grad.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from numba import njit, prange
from torch import Tensor

from gaussedit.render.projection import ALPHA_THRESHOLD, FOV_CLAMP, MAX_EXTENT, MAX_RADIUS, Projection
from gaussedit_cpu import simd, simd_lanes
from gaussedit_cpu.simd import WIDTH
from gaussedit_cpu.threads import GAUSSIAN_CHUNK, numba_threads

F32 = np.float32
ZERO = F32(0.0)
HALF = F32(0.5)
ONE = F32(1.0)
TWO = F32(2.0)
ALPHA_MIN = F32(ALPHA_THRESHOLD)
EXTENT = F32(MAX_EXTENT)
CLAMP = F32(FOV_CLAMP)
RADIUS_CAP = F32(MAX_RADIUS)
QUAT_EPS = F32(1e-12)
BLOCK_CHUNK = GAUSSIAN_CHUNK // WIDTH
"""Blocks of 16 Gaussians a numba thread takes at a time."""


@njit(cache=True, inline="always")
def _rotmat(qw, qx, qy, qz):
    """Rotation matrix (row-major 9-tuple) of a normalised wxyz quaternion."""
    return (
        ONE - TWO * (qy * qy + qz * qz), TWO * (qx * qy - qw * qz), TWO * (qx * qz + qw * qy),
        TWO * (qx * qy + qw * qz), ONE - TWO * (qx * qx + qz * qz), TWO * (qy * qz - qw * qx),
        TWO * (qx * qz - qw * qy), TWO * (qy * qz + qw * qx), ONE - TWO * (qx * qx + qy * qy),
    )  # fmt: skip


@njit(cache=True, inline="always")
def _world_covar(rot, sx, sy, sz):
    """Upper triangle (s00, s01, s02, s11, s12, s22) of R diag(s)^2 R^T."""
    m00, m01, m02 = rot[0] * sx, rot[1] * sy, rot[2] * sz
    m10, m11, m12 = rot[3] * sx, rot[4] * sy, rot[5] * sz
    m20, m21, m22 = rot[6] * sx, rot[7] * sy, rot[8] * sz
    return (
        m00 * m00 + m01 * m01 + m02 * m02,
        m00 * m10 + m01 * m11 + m02 * m12,
        m00 * m20 + m01 * m21 + m02 * m22,
        m10 * m10 + m11 * m11 + m12 * m12,
        m10 * m20 + m11 * m21 + m12 * m22,
        m20 * m20 + m21 * m21 + m22 * m22,
    )


@njit(cache=True, inline="always")
def _covar_grad_m(rot, sx, sy, sz, gs):
    """d loss / d M (row-major 9-tuple) for cov = M M^T, M = R diag(s), given the symmetric d loss / d cov."""
    g00, g01, g02, g11, g12, g22 = gs
    m = (
        rot[0] * sx, rot[1] * sy, rot[2] * sz,
        rot[3] * sx, rot[4] * sy, rot[5] * sz,
        rot[6] * sx, rot[7] * sy, rot[8] * sz,
    )  # fmt: skip
    return (
        TWO * (g00 * m[0] + g01 * m[3] + g02 * m[6]),
        TWO * (g00 * m[1] + g01 * m[4] + g02 * m[7]),
        TWO * (g00 * m[2] + g01 * m[5] + g02 * m[8]),
        TWO * (g01 * m[0] + g11 * m[3] + g12 * m[6]),
        TWO * (g01 * m[1] + g11 * m[4] + g12 * m[7]),
        TWO * (g01 * m[2] + g11 * m[5] + g12 * m[8]),
        TWO * (g02 * m[0] + g12 * m[3] + g22 * m[6]),
        TWO * (g02 * m[1] + g12 * m[4] + g22 * m[7]),
        TWO * (g02 * m[2] + g12 * m[5] + g22 * m[8]),
    )


@njit(cache=True, inline="always")
def _sandwich(v, s):
    """V S V^T for a row-major 3x3 V (9-tuple) and a symmetric S (upper-triangle 6-tuple); upper triangle."""
    s00, s01, s02, s11, s12, s22 = s
    # rows of V S
    a0 = v[0] * s00 + v[1] * s01 + v[2] * s02
    a1 = v[0] * s01 + v[1] * s11 + v[2] * s12
    a2 = v[0] * s02 + v[1] * s12 + v[2] * s22
    b0 = v[3] * s00 + v[4] * s01 + v[5] * s02
    b1 = v[3] * s01 + v[4] * s11 + v[5] * s12
    b2 = v[3] * s02 + v[4] * s12 + v[5] * s22
    c0 = v[6] * s00 + v[7] * s01 + v[8] * s02
    c1 = v[6] * s01 + v[7] * s11 + v[8] * s12
    c2 = v[6] * s02 + v[7] * s12 + v[8] * s22
    return (
        a0 * v[0] + a1 * v[1] + a2 * v[2],
        a0 * v[3] + a1 * v[4] + a2 * v[5],
        a0 * v[6] + a1 * v[7] + a2 * v[8],
        b0 * v[3] + b1 * v[4] + b2 * v[5],
        b0 * v[6] + b1 * v[7] + b2 * v[8],
        c0 * v[6] + c1 * v[7] + c2 * v[8],
    )


@njit(cache=True, inline="always")
def _fov_limits(k, width, height):
    """(fx, fy, cx, cy, lim_x_neg, lim_x_pos, lim_y_neg, lim_y_pos) of a (3, 3) intrinsics array."""
    fx, fy, cx, cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
    tan_x = HALF * F32(width) / fx
    tan_y = HALF * F32(height) / fy
    return (
        fx, fy, cx, cy,
        cx / fx + CLAMP * tan_x, (F32(width) - cx) / fx + CLAMP * tan_x,
        cy / fy + CLAMP * tan_y, (F32(height) - cy) / fy + CLAMP * tan_y,
    )  # fmt: skip


@njit(cache=True, inline="always")
def _normalized(qw, qx, qy, qz):
    """The normalised quaternion (scalars or rows) and the inverse of its original norm."""
    norm = simd.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    inv = ONE / max(norm, QUAT_EPS)
    return qw * inv, qx * inv, qy * inv, qz * inv, inv


@njit(cache=True, inline="always")
def _extent(op):
    """Screen extent in standard deviations, ``min(3.33, sqrt(2 ln(255 o)))`` (0 below the alpha threshold)."""
    return min(EXTENT, math.sqrt(TWO * math.log(op / ALPHA_MIN))) if op >= ALPHA_MIN else ZERO


@njit(cache=True, inline="always")
def _camera_mean(vm, px, py, pz):
    """The mean in camera coordinates (scalars or rows)."""
    mx = vm[0, 0] * px + vm[0, 1] * py + vm[0, 2] * pz + vm[0, 3]
    my = vm[1, 0] * px + vm[1, 1] * py + vm[1, 2] * pz + vm[1, 3]
    mz = vm[2, 0] * px + vm[2, 1] * py + vm[2, 2] * pz + vm[2, 3]
    return mx, my, mz


@njit(cache=True, inline="always")
def _project_pair(cov, px, py, pz, op, ext, vm, fov, width, height, eps2d, near, far):
    """One camera's projection of one Gaussian (scalars) or of 16 (rows of lanes), branch free.

    Returns:
        (depth, keep, u, v, conic a, b, c, rx, ry): keep is false (a mask for rows) for culled pairs, whose other
        values are then meaningless; rx, ry are the integral radii as floats.
    """
    mx, my, mz = _camera_mean(vm, px, py, pz)
    rv = (vm[0, 0], vm[0, 1], vm[0, 2], vm[1, 0], vm[1, 1], vm[1, 2], vm[2, 0], vm[2, 1], vm[2, 2])
    cc = _sandwich(rv, cov)
    fx, fy, cx, cy, lxn, lxp, lyn, lyp = fov
    rz = ONE / mz
    tx = mz * min(lxp, max(-lxn, mx * rz))
    ty = mz * min(lyp, max(-lyn, my * rz))
    j00 = fx * rz
    j02 = -fx * tx * rz * rz
    j11 = fy * rz
    j12 = -fy * ty * rz * rz
    # cov2d = J cc J^T with J = [[j00, 0, j02], [0, j11, j12]]
    c00 = j00 * (j00 * cc[0] + j02 * cc[2]) + j02 * (j00 * cc[2] + j02 * cc[5]) + eps2d
    c01 = j11 * (j00 * cc[1] + j02 * cc[4]) + j12 * (j00 * cc[2] + j02 * cc[5])
    c11 = j11 * (j11 * cc[3] + j12 * cc[4]) + j12 * (j11 * cc[4] + j12 * cc[5]) + eps2d
    det = c00 * c11 - c01 * c01
    rx = min(simd.ceil(ext * simd.sqrt(c00)), RADIUS_CAP)
    ry = min(simd.ceil(ext * simd.sqrt(c11)), RADIUS_CAP)
    u = fx * mx * rz + cx
    v = fy * my * rz + cy
    keep = (mz >= near) & (mz <= far) & (det > ZERO) & (op >= ALPHA_MIN) & ((rx > ZERO) | (ry > ZERO))
    keep = keep & (u + rx > ZERO) & (u - rx < F32(width)) & (v + ry > ZERO) & (v - ry < F32(height))
    return mz, keep, u, v, c11 / det, -c01 / det, c00 / det, rx, ry


@njit(parallel=True, cache=True)
def project_fwd(
    means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near, far,
    means2d, conics, depths, radii,
):  # fmt: skip
    """Project N Gaussians into C cameras (outputs written in place; culled pairs get zeros and radii 0).

    Blocks of 16 Gaussians are projected as rows of 16 lanes (:mod:`gaussedit_cpu.simd`), the last partial
    block one Gaussian at a time by the same code, so every pair gets the same bits either way.

    Shape:
        means (N, 3), quats (N, 4) wxyz, scales (N, 3), opacities (C, N), viewmats (C, 4, 4), Ks (C, 3, 3),
        float32. Outputs: means2d (C, N, 2), conics (C, N, 3), depths (C, N) float32, radii (C, N, 2) int32.
    """
    n = means.shape[0]
    for blk in prange((n + WIDTH - 1) // WIDTH):
        _fwd_block(
            blk * WIDTH, means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near, far,
            means2d, conics, depths, radii,
        )  # fmt: skip


@njit(cache=True)
def _fwd_block(
    g0, means, quats, scales, opacities, viewmats, Ks, width, height, eps2d, near, far, means2d, conics, depths,
    radii,
):  # fmt: skip
    """:func:`project_fwd` of the Gaussians g0 .. g0 + 15 (as rows of lanes) or of the last partial block (one by
    one: the same operations)."""
    n_cams = viewmats.shape[0]
    n = means.shape[0]
    if g0 + WIDTH <= n:
        q = simd_lanes.load_cols(quats, g0, 4)
        sc = simd_lanes.load_cols(scales, g0, 3)
        p = simd_lanes.load_cols(means, g0, 3)
        qw, qx, qy, qz, _ = _normalized(q[0], q[1], q[2], q[3])
        cov = _world_covar(_rotmat(qw, qx, qy, qz), sc[0], sc[1], sc[2])
        ext = np.empty(WIDTH, dtype=np.float32)
        for cam in range(n_cams):
            ops = opacities[cam]
            for j in range(WIDTH):
                ext[j] = _extent(ops[g0 + j])
            mz, keep, u, v, ca, cb, cc, rx, ry = _project_pair(
                cov, p[0], p[1], p[2], simd.load(ops, g0), simd.load(ext, 0), viewmats[cam],
                _fov_limits(Ks[cam], width, height), width, height, eps2d, near, far,
            )  # fmt: skip
            simd.store(depths[cam], g0, mz)
            simd_lanes.store_cols(means2d[cam], g0, (simd.where(keep, u, ZERO), simd.where(keep, v, ZERO)))
            simd_lanes.store_cols(
                conics[cam], g0, (simd.where(keep, ca, ZERO), simd.where(keep, cb, ZERO), simd.where(keep, cc, ZERO))
            )  # fmt: skip
            simd_lanes.store_cols(radii[cam], g0, (simd.where(keep, rx, ZERO), simd.where(keep, ry, ZERO)))
        return
    for g in range(g0, n):
        qw, qx, qy, qz, _ = _normalized(quats[g, 0], quats[g, 1], quats[g, 2], quats[g, 3])
        cov = _world_covar(_rotmat(qw, qx, qy, qz), scales[g, 0], scales[g, 1], scales[g, 2])
        for cam in range(n_cams):
            op = opacities[cam, g]
            mz, keep, u, v, ca, cb, cc, rx, ry = _project_pair(
                cov, means[g, 0], means[g, 1], means[g, 2], op, _extent(op), viewmats[cam],
                _fov_limits(Ks[cam], width, height), width, height, eps2d, near, far,
            )  # fmt: skip
            depths[cam, g] = mz
            means2d[cam, g, 0] = u if keep else ZERO
            means2d[cam, g, 1] = v if keep else ZERO
            conics[cam, g, 0] = ca if keep else ZERO
            conics[cam, g, 1] = cb if keep else ZERO
            conics[cam, g, 2] = cc if keep else ZERO
            radii[cam, g, 0] = np.int32(rx) if keep else np.int32(0)
            radii[cam, g, 1] = np.int32(ry) if keep else np.int32(0)


@njit(cache=True, inline="always")
def _vjp_pair(cov, px, py, pz, vm, fov, culled, ia, ib, ic, v_ca, v_cb, v_cc, vu, vv, vz, acc):
    """One camera's term of the projection's vector-Jacobian product (scalars or rows), added to ``acc`` =
    (d loss / d world mean (3), d loss / d world covariance (upper triangle, 6)). Culled pairs (``culled``)
    only pass the depth gradient."""
    gm0, gm1, gm2, gs00, gs01, gs02, gs11, gs12, gs22 = acc
    mx, my, mz = _camera_mean(vm, px, py, pz)
    rv = (vm[0, 0], vm[0, 1], vm[0, 2], vm[1, 0], vm[1, 1], vm[1, 2], vm[2, 0], vm[2, 1], vm[2, 2])
    cc = _sandwich(rv, cov)
    fx, fy, _, _, lxn, lxp, lyn, lyp = fov
    rz = ONE / mz
    rz2 = rz * rz
    ux = mx * rz
    uy = my * rz
    tx = mz * min(lxp, max(-lxn, ux))
    ty = mz * min(lyp, max(-lyn, uy))
    j00 = fx * rz
    j02 = -fx * tx * rz2
    j11 = fy * rz
    j12 = -fy * ty * rz2
    # conic = inverse(S2): d S2 = -S2^-1 G S2^-1 with G the symmetric gradient of the inverse
    ga, gb, gc = v_ca, HALF * v_cb, v_cc
    # P = Inv G, then V = -P Inv (symmetric)
    p00 = ia * ga + ib * gb
    p01 = ia * gb + ib * gc
    p10 = ib * ga + ic * gb
    p11 = ib * gb + ic * gc
    w00 = -(p00 * ia + p01 * ib)
    w01 = -(p00 * ib + p01 * ic)
    w11 = -(p10 * ib + p11 * ic)
    # cov2d = J cc J^T: d cc = J^T W J, d J = 2 W J cc
    # J^T W J with J rows (j00, 0, j02), (0, j11, j12)
    a0 = w00 * j00
    a2 = w00 * j02 + w01 * j12
    b1 = w11 * j11
    b2 = w01 * j02 + w11 * j12
    e0 = w01 * j00  # (W J)[1][0]
    e1 = w01 * j11  # (W J)[0][1]
    # W J = [[a0, e1, a2], [e0, b1, b2]]
    d00 = j00 * a0
    d01 = j00 * e1
    d02 = j00 * a2
    d11 = j11 * b1
    d12 = j11 * b2
    d22 = j02 * a2 + j12 * b2
    d10 = j11 * e0
    d20 = j02 * a0 + j12 * e0
    d21 = j02 * e1 + j12 * b1
    # symmetric gradient of cc (full matrix entries)
    g00, g11, g22 = d00, d11, d22
    g01 = HALF * (d01 + d10)
    g02 = HALF * (d02 + d20)
    g12 = HALF * (d12 + d21)
    # d J = 2 (W J) cc, entries needed: (0,0), (0,2), (1,1), (1,2)
    vj00 = TWO * (a0 * cc[0] + e1 * cc[1] + a2 * cc[2])
    vj02 = TWO * (a0 * cc[2] + e1 * cc[4] + a2 * cc[5])
    vj11 = TWO * (e0 * cc[1] + b1 * cc[3] + b2 * cc[4])
    vj12 = TWO * (e0 * cc[2] + b1 * cc[4] + b2 * cc[5])
    gx = fx * rz * vu
    gy = fy * rz * vv
    gz = -(fx * mx * vu + fy * my * vv) * rz2 + vz
    gz += -fx * rz2 * vj00 - fy * rz2 * vj11
    rz3 = rz2 * rz
    in_x = (ux > -lxn) & (ux < lxp)
    gx = simd.select(in_x, gx + -fx * rz2 * vj02, gx)
    gz = simd.select(in_x, gz + TWO * fx * tx * rz3 * vj02, gz + fx * tx * rz3 * vj02)
    in_y = (uy > -lyn) & (uy < lyp)
    gy = simd.select(in_y, gy + -fy * rz2 * vj12, gy)
    gz = simd.select(in_y, gz + TWO * fy * ty * rz3 * vj12, gz + fy * ty * rz3 * vj12)
    # camera -> world: mean grad R^T g, covariance grad R^T Gc R
    gm0 = simd.select(culled, gm0 + vm[2, 0] * vz, gm0 + (vm[0, 0] * gx + vm[1, 0] * gy + vm[2, 0] * gz))
    gm1 = simd.select(culled, gm1 + vm[2, 1] * vz, gm1 + (vm[0, 1] * gx + vm[1, 1] * gy + vm[2, 1] * gz))
    gm2 = simd.select(culled, gm2 + vm[2, 2] * vz, gm2 + (vm[0, 2] * gx + vm[1, 2] * gy + vm[2, 2] * gz))
    rt = (rv[0], rv[3], rv[6], rv[1], rv[4], rv[7], rv[2], rv[5], rv[8])
    gw = _sandwich(rt, (g00, g01, g02, g11, g12, g22))
    return (
        gm0, gm1, gm2,
        simd.select(culled, gs00, gs00 + gw[0]), simd.select(culled, gs01, gs01 + gw[1]),
        simd.select(culled, gs02, gs02 + gw[2]), simd.select(culled, gs11, gs11 + gw[3]),
        simd.select(culled, gs12, gs12 + gw[4]), simd.select(culled, gs22, gs22 + gw[5]),
    )  # fmt: skip


@njit(cache=True, inline="always")
def _vjp_gaussian(rot, sx, sy, sz, qw, qx, qy, qz, qinv, acc):
    """d loss / d (mean (3), scale (3), quaternion (4)) from the world-space gradients ``acc``."""
    gm0, gm1, gm2, gs00, gs01, gs02, gs11, gs12, gs22 = acc
    # cov = M M^T, M = R diag(s): d M = 2 Gs M; d R[i, j] = dM[i, j] s_j; d s_j = sum_i dM[i, j] R[i, j]
    dm = _covar_grad_m(rot, sx, sy, sz, (gs00, gs01, gs02, gs11, gs12, gs22))
    vs0 = dm[0] * rot[0] + dm[3] * rot[3] + dm[6] * rot[6]
    vs1 = dm[1] * rot[1] + dm[4] * rot[4] + dm[7] * rot[7]
    vs2 = dm[2] * rot[2] + dm[5] * rot[5] + dm[8] * rot[8]
    vr = (
        dm[0] * sx, dm[1] * sy, dm[2] * sz,
        dm[3] * sx, dm[4] * sy, dm[5] * sz,
        dm[6] * sx, dm[7] * sy, dm[8] * sz,
    )  # fmt: skip
    # rotation matrix -> normalised quaternion
    dw = TWO * (-qz * vr[1] + qy * vr[2] + qz * vr[3] - qx * vr[5] - qy * vr[6] + qx * vr[7])
    dx = TWO * (
        qy * vr[1] + qz * vr[2] + qy * vr[3] - TWO * qx * vr[4] - qw * vr[5] + qz * vr[6] + qw * vr[7]
        - TWO * qx * vr[8]
    )
    dy = TWO * (
        -TWO * qy * vr[0] + qx * vr[1] + qw * vr[2] + qx * vr[3] + qz * vr[5] - qw * vr[6] + qz * vr[7]
        - TWO * qy * vr[8]
    )
    dz = TWO * (
        -TWO * qz * vr[0] - qw * vr[1] + qx * vr[2] + qw * vr[3] - TWO * qz * vr[4] + qy * vr[5] + qx * vr[6]
        + qy * vr[7]
    )
    # normalisation q / |q|: d q = (d qn - qn (qn . d qn)) / |q|
    dot = qw * dw + qx * dx + qy * dy + qz * dz
    return (
        (gm0, gm1, gm2), (vs0, vs1, vs2),
        ((dw - qw * dot) * qinv, (dx - qx * dot) * qinv, (dy - qy * dot) * qinv, (dz - qz * dot) * qinv),
    )  # fmt: skip


@njit(parallel=True, cache=True)
def project_bwd(
    means, quats, scales, viewmats, Ks, width, height, eps2d, radii, conics,
    v_means2d, v_conics, v_depths, v_means, v_quats, v_scales, frozen=0,
):  # fmt: skip
    """Vector-Jacobian product of :func:`project_fwd` (gradients written into v_means, v_quats, v_scales).

    Blocks of 16 Gaussians as rows of lanes, the last partial block one at a time by the same code.

    Shape:
        v_means2d (C, N, 2), v_conics (C, N, 3), v_depths (C, N) float32 incoming gradients;
        v_means (N, 3), v_quats (N, 4), v_scales (N, 3) float32 outputs, every row written. Culled pairs only
        pass the depth gradient (the depth of a culled Gaussian is still its camera z). The first ``frozen``
        Gaussians need no gradient: their rows get zeros (and blocks of them no work).
    """
    n = means.shape[0]
    for blk in prange((n + WIDTH - 1) // WIDTH):
        _bwd_block(
            blk * WIDTH, means, quats, scales, viewmats, Ks, width, height, eps2d, radii, conics,
            v_means2d, v_conics, v_depths, v_means, v_quats, v_scales, frozen,
        )  # fmt: skip


@njit(cache=True)
def _bwd_block(
    g0, means, quats, scales, viewmats, Ks, width, height, eps2d, radii, conics,
    v_means2d, v_conics, v_depths, v_means, v_quats, v_scales, frozen,
):  # fmt: skip
    """:func:`project_bwd` of the Gaussians g0 .. g0 + 15 (as rows of lanes) or of the last partial block (one by
    one: the same operations)."""
    n_cams = viewmats.shape[0]
    n = means.shape[0]
    if g0 + WIDTH <= n:
        if g0 + WIDTH <= frozen:
            zero = simd.splat(ZERO)
            simd_lanes.store_cols(v_means, g0, (zero, zero, zero))
            simd_lanes.store_cols(v_scales, g0, (zero, zero, zero))
            simd_lanes.store_cols(v_quats, g0, (zero, zero, zero, zero))
            return
        q = simd_lanes.load_cols(quats, g0, 4)
        sc = simd_lanes.load_cols(scales, g0, 3)
        p = simd_lanes.load_cols(means, g0, 3)
        qw, qx, qy, qz, qinv = _normalized(q[0], q[1], q[2], q[3])
        rot = _rotmat(qw, qx, qy, qz)
        cov = _world_covar(rot, sc[0], sc[1], sc[2])
        zero = simd.splat(ZERO)
        acc = (zero, zero, zero, zero, zero, zero, zero, zero, zero)
        for cam in range(n_cams):
            r = simd_lanes.load_cols(radii[cam], g0, 2)
            con = simd_lanes.load_cols(conics[cam], g0, 3)
            vc = simd_lanes.load_cols(v_conics[cam], g0, 3)
            vm2 = simd_lanes.load_cols(v_means2d[cam], g0, 2)
            acc = _vjp_pair(
                cov, p[0], p[1], p[2], viewmats[cam], _fov_limits(Ks[cam], width, height),
                (r[0] <= ZERO) & (r[1] <= ZERO), con[0], con[1], con[2], vc[0], vc[1], vc[2], vm2[0], vm2[1],
                simd.load(v_depths[cam], g0), acc,
            )  # fmt: skip
        vmean, vscale, vquat = _vjp_gaussian(rot, sc[0], sc[1], sc[2], qw, qx, qy, qz, qinv, acc)
        live = simd.lane_index() + F32(g0) >= F32(frozen)  # the first frozen rows get zeros
        simd_lanes.store_cols(v_means, g0, (simd.where(live, vmean[0], ZERO), simd.where(live, vmean[1], ZERO),
                                      simd.where(live, vmean[2], ZERO)))  # fmt: skip
        simd_lanes.store_cols(v_scales, g0, (simd.where(live, vscale[0], ZERO), simd.where(live, vscale[1], ZERO),
                                       simd.where(live, vscale[2], ZERO)))  # fmt: skip
        simd_lanes.store_cols(v_quats, g0, (simd.where(live, vquat[0], ZERO), simd.where(live, vquat[1], ZERO),
                                      simd.where(live, vquat[2], ZERO), simd.where(live, vquat[3], ZERO)))  # fmt: skip
    else:
        for g in range(g0, n):
            if g < frozen:
                for k in range(3):
                    v_means[g, k] = ZERO
                    v_scales[g, k] = ZERO
                for k in range(4):
                    v_quats[g, k] = ZERO
                continue
            qw, qx, qy, qz, qinv = _normalized(quats[g, 0], quats[g, 1], quats[g, 2], quats[g, 3])
            rot = _rotmat(qw, qx, qy, qz)
            cov = _world_covar(rot, scales[g, 0], scales[g, 1], scales[g, 2])
            acc = (ZERO, ZERO, ZERO, ZERO, ZERO, ZERO, ZERO, ZERO, ZERO)
            for cam in range(n_cams):
                acc = _vjp_pair(
                    cov, means[g, 0], means[g, 1], means[g, 2], viewmats[cam],
                    _fov_limits(Ks[cam], width, height), (radii[cam, g, 0] <= 0) & (radii[cam, g, 1] <= 0),
                    conics[cam, g, 0], conics[cam, g, 1], conics[cam, g, 2], v_conics[cam, g, 0],
                    v_conics[cam, g, 1], v_conics[cam, g, 2], v_means2d[cam, g, 0], v_means2d[cam, g, 1],
                    v_depths[cam, g], acc,
                )  # fmt: skip
            vmean, vscale, vquat = _vjp_gaussian(
                rot, scales[g, 0], scales[g, 1], scales[g, 2], qw, qx, qy, qz, qinv, acc
            )
            for k in range(3):
                v_means[g, k] = vmean[k]
                v_scales[g, k] = vscale[k]
            for k in range(4):
                v_quats[g, k] = vquat[k]


def _np32(t: Tensor) -> np.ndarray:
    return t.detach().to(torch.float32).contiguous().numpy()


class ProjectGaussians(torch.autograd.Function):
    """Differentiable fused projection: (means, quats, scales) -> (means2d, conics, depths), radii.

    ``forward(means, quats, scales, opacities (C, N), viewmats, Ks, params, threads, frozen=0)`` with ``params =
    (width, height, eps2d, near_plane, far_plane)`` and ``threads = (num_threads, chunk_size)`` for numba (the
    chunk size is the compositing's, in tiles: the per-Gaussian loops here split their range evenly instead).
    Opacities, viewmats and Ks get no gradient, nor do the first ``frozen`` Gaussians (zeros).
    """

    @staticmethod
    def forward(ctx, means, quats, scales, opacities, viewmats, Ks, params, threads, frozen=0):
        width, height, eps2d, near, far = params
        c, n = opacities.shape
        arrays = (_np32(means), _np32(quats), _np32(scales), _np32(opacities), _np32(viewmats), _np32(Ks))
        means2d = np.empty((c, n, 2), np.float32)
        conics = np.empty((c, n, 3), np.float32)
        depths = np.empty((c, n), np.float32)
        radii = np.empty((c, n, 2), np.int32)
        with numba_threads(threads[0], BLOCK_CHUNK):
            project_fwd(*arrays, width, height, F32(eps2d), F32(near), F32(far), means2d, conics, depths, radii)
        ctx.threads = threads
        ctx.frozen = int(frozen)
        ctx.arrays = arrays
        ctx.outputs = (radii, conics)
        ctx.params = params
        ctx.dtypes = (means.dtype, quats.dtype, scales.dtype)
        radii_t = torch.from_numpy(radii)
        ctx.mark_non_differentiable(radii_t)
        ctx.set_materialize_grads(False)  # unused outputs (the depths, often) get None, not zeros
        return torch.from_numpy(means2d), torch.from_numpy(conics), torch.from_numpy(depths), radii_t

    @staticmethod
    def backward(ctx, v_means2d, v_conics, v_depths, v_radii):
        means, quats, scales, _, viewmats, Ks = ctx.arrays
        radii, conics = ctx.outputs
        width, height, eps2d, _, _ = ctx.params
        c, n = radii.shape[:2]
        zeros = lambda *s: np.zeros(s, np.float32)  # noqa: E731
        vm2d = _np32(v_means2d) if v_means2d is not None else zeros(c, n, 2)
        vcon = _np32(v_conics) if v_conics is not None else zeros(c, n, 3)
        vdep = _np32(v_depths) if v_depths is not None else zeros(c, n)
        v_means, v_quats, v_scales = (np.empty((n, k), np.float32) for k in (3, 4, 3))  # every row written
        with numba_threads(ctx.threads[0], BLOCK_CHUNK):
            project_bwd(
                means, quats, scales, viewmats, Ks, width, height, F32(eps2d), radii, conics,
                vm2d, vcon, vdep, v_means, v_quats, v_scales, ctx.frozen,
            )  # fmt: skip
        dm, dq, ds = ctx.dtypes
        return (
            torch.from_numpy(v_means).to(dm), torch.from_numpy(v_quats).to(dq), torch.from_numpy(v_scales).to(ds),
            None, None, None, None, None, None,
        )  # fmt: skip


def project_gaussians_fused(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    *,
    eps2d: float,
    near_plane: float,
    far_plane: float,
    threads: tuple[int | None, int] = (None, 2),
    frozen_rows: int = 0,
) -> Projection:
    """:func:`gaussedit.render.projection.project_gaussians` computed by the numba kernels (float32 outputs).

    Shape:
        as the torch version; opacities (N,) or (C, N). ``threads`` is (num_threads, chunk_size) for numba.
        ``frozen_rows``: the first K Gaussians get no gradient (zeros; their backward work is skipped).
    """
    c = viewmats.shape[0]
    ops = opacities if opacities.ndim == 2 else opacities[None].expand(c, -1)
    params = (int(width), int(height), float(eps2d), float(near_plane), float(far_plane))
    means2d, conics, depths, radii = ProjectGaussians.apply(
        means, quats, scales, ops, viewmats, Ks, params, threads, int(frozen_rows)
    )
    r = radii.numpy()
    valid = torch.from_numpy((r[..., 0] > 0) | (r[..., 1] > 0))
    return Projection(means2d=means2d, conics=conics, depths=depths, radii=radii, valid=valid)
