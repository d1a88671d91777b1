"""Static equilibrium of the four-cable base as a rigid body (pure maths, no I/O).

The base is a rigid body hanging from four inextensible cables: cable i runs from its anchor
a_i (world frame) to the attachment point b_i (base frame). The base pose is world_T_base =
[R, p]; gravity acts at the centre of mass c (base frame) of the suspended mass m. Cable i pulls
with tension t_i >= 0 along u_i = (a_i - p - R b_i) / |a_i - p - R b_i|. Equilibrium is the
balance of the six-component wrench about p,

    sum_i t_i [u_i; (R b_i) x u_i] = [0, 0, m g; (R c) x (0, 0, m g)],

i.e. `A t = w`. Four cables cannot balance an arbitrary wrench in six dimensions, so an
off-centre base tilts until `w` lies in the span of A's columns: that tilt is what this module
computes.

- `settle` (forward): the pose the base settles at for given cable lengths: the taut cables keep
  their lengths and the wrench lies in the cone of the taut cables' columns (non-negative
  tensions); a cable whose tension comes out negative goes slack and the pose is solved again
  without it.
- `level_yaw_pose` (inverse): for a commanded base position, the roll and pitch (yaw held at the
  world's) at which the base is in equilibrium with all four cables taut; its cable lengths are
  what the winches must pay out.

Both are batched over poses (leading axis N) and solved by damped Gauss-Newton with
finite-difference Jacobians, vectorised over the batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_M_S2 = 9.80665
_FD_STEP = 1e-7
_MAX_ITERS = 40


@dataclass(frozen=True, slots=True, eq=False)
class RigidBase:
    """The suspended base as a rigid body.

    anchors_m: (4, 3) world frame; attachments_m: (4, 3) base frame; mass_kg: total suspended mass;
    com_m: (3,) centre of mass of the whole suspended mass in the base frame.
    """

    anchors_m: np.ndarray
    attachments_m: np.ndarray
    mass_kg: float
    com_m: np.ndarray

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    @property
    def lever_m(self) -> float:
        """Characteristic moment arm (m) that scales moments to forces in the residuals."""
        return max(float(np.mean(np.linalg.norm(self.attachments_m[:, :2], axis=1))), 0.01)


def rotations(rotvec: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of rotation vectors (N, 3) (Rodrigues, batched)."""
    w = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K[..., 1, 0], K[..., 2, 0], K[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    small = theta < 1e-12
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * K + b * (K @ K)


def rpy_rotations(roll_rad: np.ndarray, pitch_rad: np.ndarray, yaw_rad: np.ndarray) -> np.ndarray:
    """(N, 3, 3) R = Rz(yaw) Ry(pitch) Rx(roll), batched (the inclinometers' convention)."""
    cr, sr, cp, sp = np.cos(roll_rad), np.sin(roll_rad), np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.empty(np.shape(roll_rad) + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -sp, cp * sr, cp * cr
    return R


def roll_pitch_yaw(R: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw (rad) of rotations (N, 3, 3) in the `rpy_rotations` convention."""
    R = np.asarray(R, dtype=np.float64)
    return np.stack([np.arctan2(R[..., 2, 1], R[..., 2, 2]), -np.arcsin(np.clip(R[..., 2, 0], -1, 1)),
                     np.arctan2(R[..., 1, 0], R[..., 0, 0])], axis=-1)


def tilt_deg(R: np.ndarray) -> np.ndarray:
    """Angle (deg) between the base's z axis and the world's vertical, for rotations (..., 3, 3)."""
    return np.degrees(np.arccos(np.clip(np.asarray(R)[..., 2, 2], -1.0, 1.0)))


def cable_vectors(body: RigidBase, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Attachment-to-anchor vectors (N, 4, 3) and the attachment points' offsets R b_i (N, 4, 3)."""
    rb = np.einsum("nij,kj->nki", R, body.attachments_m)
    return body.anchors_m[None] - p[:, None, :] - rb, rb


def wrench_matrix(body: RigidBase, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 6, 4) unit-tension wrenches of the cables (moment rows / lever) and lengths (N, 4)."""
    v, rb = cable_vectors(body, p, R)
    lengths = np.linalg.norm(v, axis=-1)
    u = v / lengths[..., None]
    A = np.concatenate([u, np.cross(rb, u) / body.lever_m], axis=-1)  # (N, 4, 6)
    return np.swapaxes(A, 1, 2), lengths


def gravity_wrench(body: RigidBase, R: np.ndarray, com_m: np.ndarray) -> np.ndarray:
    """(N, 6) wrench the cables must supply: (0, 0, m g) and its moment about p (/ lever)."""
    f = np.array([0.0, 0.0, body.weight_n])
    rc = np.einsum("nij,nj->ni", R, com_m)
    return np.concatenate([np.broadcast_to(f, rc.shape), np.cross(rc, f) / body.lever_m], axis=-1)


def tensions_for(A: np.ndarray, w: np.ndarray, taut: np.ndarray) -> np.ndarray:
    """(N, 4) least-squares tensions (N) of the taut cables for wrenches (N, 6); slack ones are 0."""
    Am = A * taut[:, None, :]
    return np.einsum("nij,nj->ni", np.linalg.pinv(Am), w) * taut


def _gauss_newton(residual, x0: np.ndarray, tol: float = 1e-11) -> tuple[np.ndarray, np.ndarray]:
    """Batched damped Gauss-Newton on residual(x (N, k)) -> (N, r); returns x and |r| per item."""
    x = x0.copy()
    r = residual(x)
    cost = np.sum(r * r, axis=1)
    lam = np.full(len(x), 1e-6)
    k = x.shape[1]
    for _ in range(_MAX_ITERS):
        J = np.empty(r.shape + (k,))
        for j in range(k):
            dx = np.zeros_like(x)
            dx[:, j] = _FD_STEP
            J[:, :, j] = (residual(x + dx) - r) / _FD_STEP
        JtJ = np.einsum("nri,nrj->nij", J, J)
        Jtr = np.einsum("nri,nr->ni", J, r)
        step = -np.linalg.solve(JtJ + lam[:, None, None] * np.eye(k), Jtr[..., None])[..., 0]
        x_new = x + step
        r_new = residual(x_new)
        cost_new = np.sum(r_new * r_new, axis=1)
        better = cost_new < cost
        x[better], r[better], cost[better] = x_new[better], r_new[better], cost_new[better]
        lam = np.where(better, lam * 0.3, lam * 10.0)
        if np.all((cost < tol**2) | (np.max(np.abs(step), axis=1) < tol)):
            break
    return x, np.sqrt(cost)


@dataclass(frozen=True, slots=True, eq=False)
class Equilibrium:
    """Settled poses of a batch. p_m: (N, 3) base reference point (world); R: (N, 3, 3)
    world_R_base; tensions_n: (N, 4); taut: (N, 4) bool; residual: (N,) of the length and wrench
    equations (m and weight-normalised), small when the pose is a true equilibrium."""

    p_m: np.ndarray
    R: np.ndarray
    tensions_n: np.ndarray
    taut: np.ndarray
    residual: np.ndarray


def settle(body: RigidBase, lengths_m: np.ndarray, com_m: np.ndarray, p0_m: np.ndarray,
           rotvec0: np.ndarray | None = None) -> Equilibrium:
    """Forward statics: the pose (N) the base settles at with cable lengths (N, 4) and centre of
    mass com_m (N, 3) base frame, started at p0_m (N, 3) (and rotvec0, default level).

    Unknowns p and the rotation vector (6); equations: the taut cables' lengths and the wrench
    residual `w - A t*` (t* the taut cables' least-squares tensions). Cables whose tension comes
    out negative are made slack, most negative first, and the batch item is solved again.
    """
    lengths = np.asarray(lengths_m, dtype=np.float64).reshape(-1, 4)
    n = len(lengths)
    com = np.broadcast_to(np.asarray(com_m, dtype=np.float64), (n, 3))
    x = np.concatenate([np.broadcast_to(p0_m, (n, 3)), np.zeros((n, 3)) if rotvec0 is None
                        else np.broadcast_to(rotvec0, (n, 3))], axis=1).astype(np.float64)
    taut = np.ones((n, 4), dtype=bool)
    weight = body.weight_n
    for _ in range(3):
        def residual(xx: np.ndarray, taut=taut) -> np.ndarray:
            R = rotations(xx[:, 3:])
            A, L = wrench_matrix(body, xx[:, :3], R)
            w = gravity_wrench(body, R, com)
            t = tensions_for(A, w, taut)
            return np.concatenate([(L - lengths) * taut, (w - np.einsum("nij,nj->ni", A, t)) / weight], axis=1)

        x, res = _gauss_newton(residual, x)
        R = rotations(x[:, 3:])
        A, L = wrench_matrix(body, x[:, :3], R)
        t = tensions_for(A, gravity_wrench(body, R, com), taut)
        negative = (t < -1e-9 * weight) & taut
        if not negative.any():
            break
        worst = np.argmin(np.where(taut, t, np.inf), axis=1)
        rows = np.flatnonzero(negative.any(axis=1))
        taut = taut.copy()
        taut[rows, worst[rows]] = False
    return Equilibrium(x[:, :3], R, t, taut, res)


def level_yaw_pose(body: RigidBase, p_m: np.ndarray, com_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse statics: for base positions p_m (N, 3) and centres of mass com_m (N, 3) base frame,
    the rotation (N, 3, 3) with the world's yaw at which all four cables can hold the base, its
    tensions (N, 4) (least squares, may be negative where no such pose exists) and the residual
    (N,) of the wrench balance (0 when the pose is an equilibrium)."""
    p = np.asarray(p_m, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    com = np.broadcast_to(np.asarray(com_m, dtype=np.float64), (n, 3))
    taut = np.ones((n, 4), dtype=bool)

    def residual(rp: np.ndarray) -> np.ndarray:
        R = rpy_rotations(rp[:, 0], rp[:, 1], np.zeros(n))
        A, _ = wrench_matrix(body, p, R)
        w = gravity_wrench(body, R, com)
        return (w - np.einsum("nij,nj->ni", A, tensions_for(A, w, taut))) / body.weight_n

    rp, res = _gauss_newton(residual, np.zeros((n, 2)))
    R = rpy_rotations(rp[:, 0], rp[:, 1], np.zeros(n))
    A, _ = wrench_matrix(body, p, R)
    return R, tensions_for(A, gravity_wrench(body, R, com), taut), res
