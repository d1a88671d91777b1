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

Both are batched over poses (leading axis N): the pose and the tensions are the unknowns of a
square system (lengths and wrench balance), solved by Levenberg-Marquardt with its analytic
Jacobian, vectorised over the batch, each item stopping once it has converged.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rig.core.geometry import skew

GRAVITY_M_S2 = 9.80665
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
    lever_m: float = field(init=False)  # characteristic moment arm (m): scales moments to forces

    def __post_init__(self) -> None:
        lever = float(np.mean(np.linalg.norm(np.asarray(self.attachments_m)[:, :2], axis=1)))
        object.__setattr__(self, "lever_m", max(lever, 0.01))  # computed once: every residual uses it

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2


def rotations(rotvec: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotation matrices of rotation vectors (N, 3) (Rodrigues, batched)."""
    w = np.asarray(rotvec, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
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


_LEVI_CIVITA = np.zeros((3, 3, 3))
_LEVI_CIVITA[0, 1, 2] = _LEVI_CIVITA[1, 2, 0] = _LEVI_CIVITA[2, 0, 1] = 1.0
_LEVI_CIVITA[0, 2, 1] = _LEVI_CIVITA[2, 1, 0] = _LEVI_CIVITA[1, 0, 2] = -1.0


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (broadcasting) in one einsum; np.cross's generic path
    costs more than the rest of a residual for the small batches of a move."""
    return np.einsum("ijk,...j,...k->...i", _LEVI_CIVITA, a, b)


def cable_vectors(body: RigidBase, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Attachment-to-anchor vectors (N, 4, 3) and the attachment points' offsets R b_i (N, 4, 3)."""
    rb = np.einsum("nij,kj->nki", R, body.attachments_m)
    return body.anchors_m[None] - p[:, None, :] - rb, rb


def wrench_matrix(body: RigidBase, p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 6, 4) unit-tension wrenches of the cables (moment rows / lever) and lengths (N, 4)."""
    v, rb = cable_vectors(body, p, R)
    lengths = np.linalg.norm(v, axis=-1)
    u = v / lengths[..., None]
    A = np.concatenate([u, _cross(rb, u) / body.lever_m], axis=-1)  # (N, 4, 6)
    return np.swapaxes(A, 1, 2), lengths


def gravity_wrench(body: RigidBase, R: np.ndarray, com_m: np.ndarray) -> np.ndarray:
    """(N, 6) wrench the cables must supply: (0, 0, m g) and its moment about p (/ lever)."""
    f = np.array([0.0, 0.0, body.weight_n])
    rc = np.einsum("nij,nj->ni", R, com_m)
    return np.concatenate([np.broadcast_to(f, rc.shape), _cross(rc, f) / body.lever_m], axis=-1)


def tensions_for(A: np.ndarray, w: np.ndarray, taut: np.ndarray) -> np.ndarray:
    """(N, 4) least-squares tensions (N) of the taut cables for wrenches (N, 6); slack ones are 0."""
    Am = A * taut[:, None, :]
    return np.einsum("nij,nj->ni", np.linalg.pinv(Am), w) * taut


_EZ = np.array([0.0, 0.0, 1.0])


def _projected_system(body: RigidBase, p: np.ndarray, R: np.ndarray, com: np.ndarray, taut: np.ndarray,
                      moves: np.ndarray, turns: np.ndarray) -> tuple[np.ndarray, ...]:
    """The equations of a pose and their exact derivatives along D pose directions: `moves`
    (N, D, 3) translate the base, `turns` (N, D, 3) rotate it about world axes through p.

    Returns the cable lengths L (N, 4), dL (N, 4, D), and the weight-normalised wrench residual
    r = w / mg - A t* (N, 6) left by the taut cables' least-squares tensions t* (the tensions
    projected out: r = P w with P = I - A A+), with dr (N, 6, D) = P (dw - dA t*) - A+^T dA^T r,
    the derivative of that projection (exact, where a finite difference cost a solve per
    direction)."""
    lever = body.lever_m
    rb = np.einsum("nij,kj->nki", R, body.attachments_m)  # (N, 4, 3)
    v = body.anchors_m[None] - p[:, None, :] - rb
    L = np.linalg.norm(v, axis=-1)
    u = v / L[..., None]
    A = np.concatenate([u, _cross(rb, u) / lever], axis=-1) * taut[..., None]  # (N, 4, 6): A^T
    rc = np.einsum("nij,nj->ni", R, com)
    w = np.concatenate([np.broadcast_to(_EZ, rc.shape), _cross(rc, _EZ) / lever], axis=1)
    A_pinv = np.linalg.pinv(np.swapaxes(A, 1, 2))  # (N, 4, 6)
    t = np.einsum("nkr,nr->nk", A_pinv, w)
    r = w - np.einsum("nkr,nk->nr", A, t)
    drb = _cross(turns[:, :, None, :], rb[:, None])  # (N, D, 4, 3)
    dv = -moves[:, :, None, :] - drb
    dL = np.einsum("nki,ndki->ndk", u, dv)
    du = (dv - u[:, None] * dL[..., None]) / L[:, None, :, None]
    dA = np.concatenate([du, (_cross(drb, u[:, None]) + _cross(rb[:, None], du)) / lever], axis=-1)
    dA = dA * taut[:, None, :, None]  # (N, D, 4, 6)
    dw = np.concatenate([np.zeros(turns.shape), _cross(_cross(turns, rc[:, None]), _EZ) / lever], axis=-1)
    g = dw - np.einsum("ndkr,nk->ndr", dA, t)
    g = g - np.einsum("nkr,ndk->ndr", A, np.einsum("nkr,ndr->ndk", A_pinv, g))
    dr = g - np.einsum("nkr,ndk->ndr", A_pinv, np.einsum("ndkr,nr->ndk", dA, r))
    return L, np.swapaxes(dL, 1, 2), r, np.swapaxes(dr, 1, 2)


def _levenberg_marquardt(evaluate, retract, state: tuple[np.ndarray, ...], tol: float = 1e-11
                         ) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Batched damped Gauss-Newton (Levenberg-Marquardt) on F(state): `evaluate(idx, state)` ->
    residuals (n, r) and Jacobians (n, r, k) of the batch items `idx`; `retract(state, step)`
    applies steps (n, k). Items stop once converged; returns the states and |F| per item."""
    n = len(state[0])
    idx = np.arange(n)
    F, J = evaluate(idx, state)
    cost = np.sum(F * F, axis=1)
    lam = np.full(n, 1e-6)
    k = J.shape[2]
    active = np.ones(n, dtype=bool)
    for _ in range(_MAX_ITERS):
        a = np.flatnonzero(active)
        Fa, Ja = F[a], J[a]
        JtJ = np.einsum("nri,nrj->nij", Ja, Ja) + lam[a, None, None] * np.eye(k)
        step = -np.linalg.solve(JtJ, np.einsum("nri,nr->ni", Ja, Fa)[..., None])[..., 0]
        cand = retract(tuple(s[a] for s in state), step)
        F_new, J_new = evaluate(a, cand)
        cost_new = np.sum(F_new * F_new, axis=1)
        better = cost_new < cost[a]
        b = a[better]
        state = tuple(s.copy() for s in state)
        for s, c in zip(state, cand):
            s[b] = c[better]
        F[b], J[b], cost[b] = F_new[better], J_new[better], cost_new[better]
        lam[a] = np.where(better, lam[a] * 0.3, lam[a] * 10.0)
        active[a] = ~((cost[a] < tol**2) | (np.max(np.abs(step), axis=1) < tol))
        if not active.any():
            break
    return state, np.sqrt(cost)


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

    Unknowns p and the rotation (6, updated by world-frame rotation increments); equations: the
    taut cables' lengths and the wrench residual `w - A t*` (t* the taut cables' least-squares
    tensions). Cables whose tension comes out negative are made slack, most negative first, and
    the batch item is solved again from where it stopped.
    """
    lengths = np.asarray(lengths_m, dtype=np.float64).reshape(-1, 4)
    n = len(lengths)
    com = np.broadcast_to(np.asarray(com_m, dtype=np.float64), (n, 3))
    p = np.broadcast_to(np.asarray(p0_m, dtype=np.float64), (n, 3)).copy()
    R = rotations(np.zeros((n, 3)) if rotvec0 is None else np.broadcast_to(rotvec0, (n, 3)))
    moves = np.zeros((n, 6, 3))
    turns = moves.copy()
    moves[:, :3], turns[:, 3:] = np.eye(3), np.eye(3)
    taut = np.ones((n, 4), dtype=bool)
    weight = body.weight_n
    for _ in range(3):
        def evaluate(idx: np.ndarray, st: tuple[np.ndarray, ...], taut=taut) -> tuple[np.ndarray, np.ndarray]:
            L, dL, r, dr = _projected_system(body, st[0], st[1], com[idx], taut[idx], moves[idx], turns[idx])
            tk = taut[idx]
            return (np.concatenate([(L - lengths[idx]) * tk, r], axis=1),
                    np.concatenate([dL * tk[..., None], dr], axis=1))

        def retract(st: tuple[np.ndarray, ...], step: np.ndarray) -> tuple[np.ndarray, ...]:
            return st[0] + step[:, :3], np.einsum("nij,njk->nik", rotations(step[:, 3:]), st[1])

        (p, R), res = _levenberg_marquardt(evaluate, retract, (p, R))
        A, L = wrench_matrix(body, p, R)
        t = tensions_for(A, gravity_wrench(body, R, com), taut)
        negative = (t < -1e-9 * weight) & taut
        if not negative.any():
            break
        worst = np.argmin(np.where(taut, t, np.inf), axis=1)
        rows = np.flatnonzero(negative.any(axis=1))
        taut = taut.copy()
        taut[rows, worst[rows]] = False
    return Equilibrium(p, R, t, taut, res)


def level_yaw_pose(body: RigidBase, p_m: np.ndarray, com_m: np.ndarray, rp0_rad: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse statics: for base positions p_m (N, 3) and centres of mass com_m (N, 3) base frame,
    the rotation (N, 3, 3) with the world's yaw at which all four cables can hold the base, its
    tensions (N, 4) (least squares, may be negative where no such pose exists) and the residual
    (N,) of the wrench balance (0 when the pose is an equilibrium). Unknowns roll and pitch,
    started level or at rp0_rad (N, 2) (a nearby pose's, to save iterations)."""
    p = np.asarray(p_m, dtype=np.float64).reshape(-1, 3)
    n = len(p)
    com = np.broadcast_to(np.asarray(com_m, dtype=np.float64), (n, 3))
    taut = np.ones((n, 4), dtype=bool)
    pitch_axis = np.broadcast_to([0.0, 1.0, 0.0], (n, 3))

    def rotation(rp: np.ndarray) -> np.ndarray:
        return rpy_rotations(rp[:, 0], rp[:, 1], np.zeros(len(rp)))

    def evaluate(idx: np.ndarray, st: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
        R = rotation(st[0])
        # R = Ry(pitch) Rx(roll): d/droll turns about the base's x axis (R e_x), d/dpitch about the world's y
        turns = np.stack([R[:, :, 0], pitch_axis[idx]], axis=1)
        _, _, r, dr = _projected_system(body, p[idx], R, com[idx], taut[idx], np.zeros_like(turns), turns)
        return r, dr

    rp0 = np.zeros((n, 2)) if rp0_rad is None else np.broadcast_to(np.asarray(rp0_rad, dtype=np.float64), (n, 2)).copy()
    (rp,), res = _levenberg_marquardt(evaluate, lambda st, step: (st[0] + step,), (rp0,))
    R = rotation(rp)
    A, _ = wrench_matrix(body, p, R)
    return R, tensions_for(A, gravity_wrench(body, R, com), taut), res
