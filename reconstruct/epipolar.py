"""Epipolar geometry of an image pair (pure maths, one copy for every two-view route): essential
and fundamental matrices, Sampson distances, projection onto the essential manifold, pose
recovery with the cheirality test, and Levenberg-Marquardt refinement of E on pixel errors.

Conventions: the constraint is x2^T F x1 = 0 for pixels (x2^T E x1 = 0 for normalised image
coordinates K^-1 [x, y, 1]); E = [t]x R for the pose i2_T_i1 = [R | t] mapping camera-1
coordinates to camera 2. Functions taking F or E accept a (3, 3) matrix or a (C, 3, 3) stack
where they say so.
"""

from __future__ import annotations

import cv2
import numpy as np

from rig.core.geometry import skew, triangulate_dlt


def to_normalised(points_px: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixel positions -> (N, 2) normalised image coordinates K^-1 [x, y, 1]."""
    pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    h = np.column_stack([pts, np.ones(len(pts))]) @ np.linalg.inv(K).T
    return h[:, :2] / h[:, 2:3]


def homogeneous_t(points: np.ndarray) -> np.ndarray:
    """(N, 2) points -> (3, N) homogeneous columns (the layout `sampson_sq_h` wants)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.vstack([pts.T, np.ones(len(pts))])


def fundamental_from_essential(E: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """F = K2^-T E K1^-1 (pixel-to-pixel epipolar constraint). Accepts (..., 3, 3)."""
    return np.linalg.inv(K2).T @ E @ np.linalg.inv(K1)


def project_to_essential(E: np.ndarray) -> np.ndarray:
    """Closest essential matrix (singular values (1, 1, 0)) to a (3, 3) matrix, unit scale."""
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def essential_from_fundamental(F: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """E = K2^T F K1, projected onto the essential manifold."""
    return project_to_essential(K2.T @ F @ K1)


def essential_from_pose(i2_T_i1: np.ndarray) -> np.ndarray | None:
    """(3, 3) essential matrix [t]x R (unit t) of a (4, 4) relative pose; None when the
    translation is zero or not finite (no epipolar geometry)."""
    T = np.asarray(i2_T_i1, dtype=np.float64)
    n = float(np.linalg.norm(T[:3, 3]))
    if not np.isfinite(T).all() or n < 1e-12:
        return None
    return skew(T[:3, 3] / n) @ T[:3, :3]


def fundamental_from_projections(P1: np.ndarray, P2: np.ndarray) -> np.ndarray:
    """F (3, 3), unit norm, of two (3, 4) camera matrices: F = [e2]x P2 P1^+ with e2 = P2 C1
    (Hartley & Zisserman 9.2)."""
    C1 = np.linalg.svd(P1)[2][-1]
    F = skew(P2 @ C1) @ P2 @ np.linalg.pinv(P1)
    return F / np.linalg.norm(F)


def _sampson_parts(F: np.ndarray, x1t: np.ndarray, x2t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x2^T F x1 and the squared norm of its gradient, (..., N) each, for (3, N) homogeneous
    columns (last row 1) under (..., 3, 3) F: the products of all candidates are one matrix
    product each, and only the two rows of F^T x2 that the gradient needs are formed."""
    lead, n = F.shape[:-2], x1t.shape[-1]
    Fx1 = (F.reshape(-1, 3) @ x1t).reshape(*lead, 3, n)
    Ftx2 = (np.swapaxes(F[..., :, :2], -1, -2).reshape(-1, 3) @ x2t).reshape(*lead, 2, n)
    residual = x2t[0] * Fx1[..., 0, :]
    residual += x2t[1] * Fx1[..., 1, :]
    residual += Fx1[..., 2, :]                       # x2t[2] is 1
    grad = Fx1[..., :2, :]
    grad *= grad
    Ftx2 *= Ftx2
    den = grad[..., 0, :] + grad[..., 1, :]
    den += Ftx2[..., 0, :]
    den += Ftx2[..., 1, :]
    return residual, den


def sampson_sq_h(F: np.ndarray, x1t: np.ndarray, x2t: np.ndarray) -> np.ndarray:
    """Squared Sampson distances for (3, N) homogeneous columns (last row 1); F (3, 3) -> (N,),
    (C, 3, 3) -> (C, N); inf where the gradient vanishes."""
    residual, den = _sampson_parts(F, x1t, x2t)
    num = residual * residual
    with np.errstate(divide="ignore", invalid="ignore"):
        num /= den
    num[~(den > 0)] = np.inf
    return num


def sampson_signed_h(F: np.ndarray, x1t: np.ndarray, x2t: np.ndarray) -> np.ndarray:
    """Signed Sampson residuals (x2^T F x1 / gradient norm; squares are `sampson_sq_h`) for
    (3, N) homogeneous columns (last row 1) under (..., 3, 3) F -> (..., N); 0 where the
    gradient vanishes."""
    residual, den = _sampson_parts(F, x1t, x2t)
    with np.errstate(divide="ignore", invalid="ignore"):
        residual /= np.sqrt(den)
    residual[~(den > 0)] = 0.0
    return residual


def sampson_sq(F: np.ndarray, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
    """Squared Sampson distances of (N, 2) correspondences under (3, 3) or stacked (C, 3, 3) F,
    in the squared units of p1/p2 (px^2 for pixels). Returns (N,) or (C, N)."""
    return sampson_sq_h(F, homogeneous_t(p1), homogeneous_t(p2))


def essential_least_squares(x1n: np.ndarray, x2n: np.ndarray) -> np.ndarray | None:
    """(3, 3) linear least-squares essential matrix of >= 8 normalised correspondences (N, 2):
    the eight-point null vector (isotropically conditioned) projected onto the essential
    manifold. None with fewer than 8 points."""
    if len(x1n) < 8:
        return None

    def conditioner(x):
        c = x.mean(axis=0)
        s = np.sqrt(2.0) / max(float(np.mean(np.linalg.norm(x - c, axis=1))), 1e-12)
        return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])

    T1, T2 = conditioner(x1n), conditioner(x2n)
    a, b = homogeneous_t(x1n).T @ T1.T, homogeneous_t(x2n).T @ T2.T
    A = (b[:, :, None] * a[:, None, :]).reshape(-1, 9)   # row k: kron(b_k, a_k), b^T M a = 0
    M = np.linalg.svd(A, full_matrices=False)[2][-1].reshape(3, 3)
    return project_to_essential(T2.T @ M @ T1)


def essential_rotations(E: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The two rotations and the unit baseline of E ~ [t]x R by SVD, for (3, 3) or (..., 3, 3) E:
    E = U diag(1, 1, 0) V^T, W = [[0, -1, 0], [1, 0, 0], [0, 0, 1]], R1 = U W V^T, R2 = U W^T V^T
    (its "twisted pair", 180 degrees about the baseline), t = U[:, 2]; U and V are sign-fixed so
    both rotations have det +1. Returns (R1, R2, t) with shapes (..., 3, 3), (..., 3, 3), (..., 3)."""
    U, _, Vt = np.linalg.svd(E)
    U = U * np.sign(np.linalg.det(U))[..., None, None]
    Vt = Vt * np.sign(np.linalg.det(Vt))[..., None, None]
    W = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = U[..., :, 2]
    return U @ W @ Vt, U @ W.T @ Vt, t / np.linalg.norm(t, axis=-1, keepdims=True)


def decompose_essential(E: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The four (R, t) with E ~ [t]x R (t unit) of a (3, 3) E: (R1, t), (R1, -t), (R2, t),
    (R2, -t) (`essential_rotations`); cheirality picks one (`select_by_cheirality`)."""
    R1, R2, t = essential_rotations(E)
    return [(R1, t), (R1, -t), (R2, t), (R2, -t)]


def triangulate_pair(R: np.ndarray, t: np.ndarray, x1n: np.ndarray, x2n: np.ndarray) -> np.ndarray:
    """(N, 3) points in camera 1's frame of (N, 2) normalised correspondences, triangulated
    linearly (DLT) with cameras [I | 0] and [R | t] (non-finite where the rays do not meet)."""
    P = np.stack([np.hstack([np.eye(3), np.zeros((3, 1))]), np.hstack([R, np.reshape(t, (3, 1))])])
    X = triangulate_dlt(np.broadcast_to(P, (len(x1n), 2, 3, 4)), np.stack([x1n, x2n], axis=1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[:, :3] / X[:, 3:4]


def pair_depths(R: np.ndarray, t: np.ndarray, x1n: np.ndarray, x2n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) depths in camera 1 and in camera 2 of `triangulate_pair`'s points."""
    X = triangulate_pair(R, t, x1n, x2n)
    return X[:, 2], (X @ R.T + np.reshape(t, 3))[:, 2]


def select_by_cheirality(poses: list[tuple[np.ndarray, np.ndarray]], x1n: np.ndarray,
                         x2n: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The (R, t) of `poses` that puts most (N, 2) normalised correspondences in front of both
    cameras. Returns (R (3, 3), t (3,), in_front (N,) bool)."""
    best = None
    for R, t in poses:
        z1, z2 = pair_depths(R, t, x1n, x2n)
        front = np.isfinite(z1) & np.isfinite(z2) & (z1 > 0) & (z2 > 0)
        if best is None or front.sum() > best[2].sum():
            best = (R, t, front)
    return best


def median_parallax_deg(R: np.ndarray, x1n: np.ndarray, x2n: np.ndarray) -> float:
    """Median angle (degrees) between the rays of image 2 and the rotated rays of image 1: the
    parallax left once the rotation is compensated (0 under a pure rotation)."""
    if len(x1n) == 0:
        return 0.0
    r1 = np.column_stack([x1n, np.ones(len(x1n))]) @ R.T
    r2 = np.column_stack([x2n, np.ones(len(x2n))])
    r1 /= np.linalg.norm(r1, axis=1, keepdims=True)
    r2 /= np.linalg.norm(r2, axis=1, keepdims=True)
    return float(np.degrees(np.median(np.arccos(np.clip((r1 * r2).sum(axis=1), -1.0, 1.0)))))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two (3,) vectors, term by term as np.cross forms it (without its dispatch)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _tangent_basis(t: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane orthogonal to the unit vector t."""
    a = np.eye(3)[int(np.argmin(np.abs(t)))]
    b1 = _cross(t, a)
    b1 /= np.linalg.norm(b1)
    return np.column_stack([b1, _cross(t, b1)])


def refine_essential_sampson(E: np.ndarray, p1: np.ndarray, p2: np.ndarray, K1: np.ndarray, K2: np.ndarray,
                             max_iters: int = 15) -> np.ndarray:
    """E = [t]x R refined by Levenberg-Marquardt on the signed pixel Sampson residuals of the
    (N, 2) pixel correspondences p1, p2 (inliers), so the fit minimises image error rather than
    the algebraic one.

    Five parameters: a rotation vector applied to the decomposition's R0 and a step of the unit
    translation in its tangent plane; forward-difference Jacobian from one stacked evaluation of
    the 6 perturbed models (the translation steps share the unperturbed rotation's Rodrigues);
    stops when the cost decreases by less than 1e-6 relatively."""
    # E ~ +-[t]x R0 for either rotation of the decomposition; the sign does not affect Sampson.
    R0, _, t0 = cv2.decomposeEssentialMat(E)
    t0 = t0.ravel() / np.linalg.norm(t0)
    B = _tangent_basis(t0)
    K1i, K2iT = np.linalg.inv(K1), np.linalg.inv(K2).T
    x1t, x2t = homogeneous_t(p1), homogeneous_t(p2)
    step = 1e-7
    steps = np.vstack([np.zeros(5), step * np.eye(5)])    # rows of [x, x + step e_1 .. e_5] - x

    def models(X: np.ndarray, rotations: list[np.ndarray]) -> np.ndarray:   # (S, 5) -> (S, 3, 3)
        t = t0 + X[:, 3:] @ B.T
        return skew(t / np.sqrt(np.add.reduce(t * t, axis=1, keepdims=True))) @ (np.array(rotations) @ R0)

    def residuals(x: np.ndarray) -> np.ndarray:           # (6, N) at x, then x + step e_k
        X = x + steps
        rotations = [cv2.Rodrigues(w)[0] for w in X[:4, :3]]
        Es = models(X, rotations + [rotations[0], rotations[0]])   # rows 4, 5 keep x's rotation
        return sampson_signed_h(K2iT @ Es @ K1i, x1t, x2t)

    x, lam = np.zeros(5), 1e-3
    stack = residuals(x)
    r, cost = stack[0], float(stack[0] @ stack[0])
    for _ in range(max_iters):
        J = ((stack[1:] - r) / step).T                    # (N, 5)
        H, g = J.T @ J, J.T @ r
        improved = False
        for _ in range(8):
            try:
                dx = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            except np.linalg.LinAlgError:
                break
            x_new = x + dx
            stack_new = residuals(x_new)
            cost_new = float(stack_new[0] @ stack_new[0])
            if cost_new < cost:
                improved = True
                break
            lam *= 10.0
        if not improved:
            break
        decrease = (cost - cost_new) / max(cost, 1e-300)
        x, stack, r, cost, lam = x_new, stack_new, stack_new[0], cost_new, max(lam / 10.0, 1e-9)
        if decrease < 1e-6:
            break
    return models(x[None], [cv2.Rodrigues(x[:3])[0]])[0]
