"""Frame conversions ENU/FLU <-> NED/FRD: the one place they are defined.

The bus uses world ENU (x east, y north, z up) and body FLU (forward, left, up); quaternions are
``[w, x, y, z]`` body→world. The X-Cell model (Gavrilets) and MAVLink use world NED and body
FRD. Every conversion between the two goes through these functions (helicopter model boundary,
MAVLink bridge). Each map is an involution: applying it twice gives the input back.

- world vector: ENU (e, n, u) <-> NED (n, e, -u)                     :func:`world_vec`
- body vector:  FLU (f, l, u) <-> FRD (f, -l, -u)                    :func:`body_vec`
- attitude:     q(FLU→ENU) <-> q(FRD→NED) = q_W ⊗ q ⊗ q_B            :func:`attitude`
  with q_W the rotation ENU<->NED (π about (1, 1, 0)/√2) and q_B the rotation FLU<->FRD
  (π about x).
- heading:      yaw_ENU (from east, counter-clockwise) <-> yaw_NED (from north, clockwise):
  ψ' = π/2 − ψ, wrapped to (−π, π]                                     :func:`yaw`
"""

from __future__ import annotations

import math

import numpy as np

_S = math.sqrt(0.5)
_QW = np.array([0.0, _S, _S, 0.0])  # world ENU <-> NED
_QB = np.array([0.0, 1.0, 0.0, 0.0])  # body FLU <-> FRD


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of quaternions ``[w, x, y, z]``."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``[w, x, y, z]`` (maps body to world)."""
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def world_vec(v) -> np.ndarray:
    """World vector ENU <-> NED (either direction): (a, b, c) -> (b, a, -c)."""
    v = np.asarray(v, dtype=float)
    return np.array([v[1], v[0], -v[2]])


def body_vec(v) -> np.ndarray:
    """Body vector FLU <-> FRD (either direction): (a, b, c) -> (a, -b, -c)."""
    v = np.asarray(v, dtype=float)
    return np.array([v[0], -v[1], -v[2]])


def attitude(q) -> np.ndarray:
    """Attitude quaternion q(FLU→ENU) <-> q(FRD→NED) (either direction), ``[w, x, y, z]``,
    returned with w >= 0."""
    r = quat_mul(quat_mul(_QW, np.asarray(q, dtype=float)), _QB)
    return -r if r[0] < 0 else r


def wrap_pi(a: float) -> float:
    """Wrap an angle to (−π, π]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def yaw(psi: float) -> float:
    """Heading ENU <-> NED (either direction): ψ' = π/2 − ψ, wrapped to (−π, π]."""
    return wrap_pi(0.5 * math.pi - psi)


def yaw_of_quaternion(q) -> float:
    """Yaw (rad) of a ``[w, x, y, z]`` quaternion in its own world frame (z-y-x Euler)."""
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def euler_to_quat(roll: float, pitch: float, yaw_: float) -> np.ndarray:
    """Quaternion ``[w, x, y, z]`` of z-y-x Euler angles (yaw, then pitch, then roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw_ / 2), math.sin(yaw_ / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def quat_to_euler(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) z-y-x Euler angles of a ``[w, x, y, z]`` quaternion."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch, math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


# ----------------------------------------------------------------------------------------
# numba versions (for njit kernels that emit ENU/FLU outputs, e.g. the X-Cell state). The
# functions above stay the definition: each ``nb_*`` evaluates the same expression in the same
# order, on scalars, and is tested against its definition for random inputs
# (tests/test_perf_paths.py). Two definitions above go through numpy's BLAS, whose x86-64
# OpenBLAS kernels fuse multiply-adds; the numba versions reproduce those fused operations
# (:func:`nb_norm4`, :func:`nb_matvec3`), so on such machines they agree bit for bit, and to
# rounding elsewhere.

from llvmlite import ir as _ir  # noqa: E402
from numba import njit as _njit  # noqa: E402
from numba import types as _types  # noqa: E402
from numba.extending import intrinsic as _intrinsic  # noqa: E402


@_intrinsic
def _fma(typingctx, a, b, c):
    """a·b + c rounded once (LLVM ``llvm.fma.f64``: exact on every target)."""
    sig = _types.float64(_types.float64, _types.float64, _types.float64)

    def codegen(context, builder, signature, args):
        d = _ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], _ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@_njit(cache=True)
def nb_fma(a, b, c):
    """a·b + c with a single rounding (float64)."""
    return _fma(a, b, c)


@_njit(cache=True)
def nb_world_vec(a, b, c):
    """:func:`world_vec` on scalars: (a, b, c) -> (b, a, -c)."""
    return b, a, -c


@_njit(cache=True)
def nb_body_vec(a, b, c):
    """:func:`body_vec` on scalars: (a, b, c) -> (a, -b, -c)."""
    return a, -b, -c


@_njit(cache=True)
def nb_quat_mul(aw, ax, ay, az, bw, bx, by, bz):
    """:func:`quat_mul` on scalars (Hamilton product a ⊗ b, [w, x, y, z])."""
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@_njit(cache=True)
def nb_attitude(w, x, y, z):
    """:func:`attitude` on scalars: q(FLU→ENU) <-> q(FRD→NED), returned with w >= 0."""
    s = _S
    a = nb_quat_mul(0.0, s, s, 0.0, w, x, y, z)
    r = nb_quat_mul(a[0], a[1], a[2], a[3], 0.0, 1.0, 0.0, 0.0)
    if r[0] < 0:
        return -r[0], -r[1], -r[2], -r[3]
    return r


@_njit(cache=True)
def nb_norm4(w, x, y, z):
    """``np.linalg.norm`` of a 4-vector (√ of OpenBLAS ddot: a fused multiply-add chain)."""
    return math.sqrt(_fma(z, z, _fma(y, y, _fma(x, x, w * w))))


@_njit(cache=True, error_model="numpy")
def nb_quat_to_matrix(qw, qx, qy, qz):
    """:func:`quat_to_matrix` on scalars: the rotation matrix (3, 3) body -> world."""
    n = nb_norm4(qw, qx, qy, qz)
    return nb_unit_quat_to_matrix(qw / n, qx / n, qy / n, qz / n)


@_njit(cache=True)
def nb_unit_quat_to_matrix(w, x, y, z):
    """Rotation matrix (3, 3) body -> world of a quaternion already of unit norm (no
    normalisation: the hot path of the vehicle models, whose integrators renormalise)."""
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z)
    R[0, 1] = 2 * (x * y - w * z)
    R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z)
    R[1, 1] = 1 - 2 * (x * x + z * z)
    R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y)
    R[2, 1] = 2 * (y * z + w * x)
    R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@_njit(cache=True)
def nb_matvec3(R, a, b, c):
    """``R @ [a, b, c]`` for a (3, 3) matrix as numpy computes it (OpenBLAS dgemv, 3 x 3: each
    row 0 + fma(r2, c, fma(r0, a, r1·b)), added to the zeroed output)."""
    return (
        0.0 + _fma(R[0, 2], c, _fma(R[0, 0], a, R[0, 1] * b)),
        0.0 + _fma(R[1, 2], c, _fma(R[1, 0], a, R[1, 1] * b)),
        0.0 + _fma(R[2, 2], c, _fma(R[2, 0], a, R[2, 1] * b)),
    )


@_njit(cache=True)
def nb_wrap_pi(a):
    """:func:`wrap_pi`: wrap an angle to (−π, π]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


@_njit(cache=True)
def nb_yaw(psi):
    """:func:`yaw`: heading ENU <-> NED, ψ' = π/2 − ψ wrapped to (−π, π]."""
    return nb_wrap_pi(0.5 * math.pi - psi)


@_njit(cache=True)
def nb_yaw_of_quaternion(w, x, y, z):
    """:func:`yaw_of_quaternion` on scalars."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


@_njit(cache=True)
def nb_euler_to_quat(roll, pitch, yaw_):
    """:func:`euler_to_quat` on scalars: [w, x, y, z] of z-y-x Euler angles."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw_ / 2), math.sin(yaw_ / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


@_njit(cache=True)
def nb_quat_to_euler(w, x, y, z):
    """:func:`quat_to_euler` on scalars: (roll, pitch, yaw) z-y-x Euler angles."""
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch, math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
