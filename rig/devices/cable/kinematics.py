"""Kinematics and statics of the four-cable suspended base (pure maths, no I/O).

Model: four winches pay cable out over pulleys whose exit points (`anchors_m`, world frame) sit
high on the frame corners. Each cable ends at an attachment point on the base (`attachments_m`,
base frame, relative to the base reference point). The base only translates (its orientation is
fixed and equal to the world's), so the base reference point p (world frame, m) fully describes
its pose and cable i has length

    L_i = |anchor_i - (p + attachment_i)|.

Cables are numbered 0..3 in winch order X, Y, Z, A.

Two static models:

- A rigid base that tilts (`com_m` set, the rig file's case): the base is a rigid body with its
  centre of mass at `com_m` (base frame); an off-centre base is not moment-balanced level, so it
  settles tilted (`rig.devices.cable.statics`). Lengths for a commanded position are those of
  the pose (world yaw, equilibrium roll and pitch) the base holds there with all four cables
  taut; forward kinematics settles the base under the measured lengths; the workspace check
  also bounds the tilt (`max_tilt_deg`) and the (unique) tensions.
- A base held level (`com_m` None: orientation fixed, moments taken by the structure): cable i
  pulls with tension t_i >= 0 along the unit vector u_i from its attachment point towards its
  anchor. Equilibrium `U t = (0, 0, m g)` with U = [u_0 .. u_3] (3x4) has a one-parameter family
  of solutions `t = t_p + lambda * n` (t_p the minimum-norm solution, n the null vector of U). A
  position is reachable when some lambda keeps every t_i within [min_tension_n, max_tension_n];
  the feasible lambda interval is found analytically, one inequality pair per cable.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from rig.core.errors import LimitError
from rig.devices.cable import statics

GRAVITY_M_S2 = 9.80665
N_CABLES = 4
_RANK_TOL = 1e-9


def format_xyz(xyz: np.ndarray) -> str:
    """"(1.20, 0.40, 0.90)": a position for messages (2 decimals, metres implied)."""
    return "(" + ", ".join(f"{v:.2f}" for v in np.asarray(xyz, dtype=float).reshape(-1)) + ")"


def _as_points(name: str, value: object) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (N_CABLES, 3):
        raise ValueError(f"{name} must have shape (4, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class CableRobotGeometry:
    """Geometry and load limits of the cable robot.

    anchors_m: (4, 3) float64, pulley exit points in the world frame (m), winch order X, Y, Z, A.
    attachments_m: (4, 3) float64, cable attachment points in the base frame (m), same order.
    base_mass_kg: suspended mass (base + arm + camera).
    min_tension_n / max_tension_n: every cable tension must stay within [min, max] (N).
    margin_m: keep-out distance inside the anchors' horizontal footprint and below the anchors.
    com_m: (3,) centre of mass of the suspended mass in the base frame (m), or None for a base
    held level. max_tilt_deg: largest equilibrium tilt the workspace check accepts.
    """

    anchors_m: np.ndarray
    attachments_m: np.ndarray
    base_mass_kg: float = 2.0
    min_tension_n: float = 2.0
    max_tension_n: float = 150.0
    margin_m: float = 0.05
    com_m: np.ndarray | None = None
    max_tilt_deg: float = 20.0

    def __post_init__(self) -> None:
        if self.com_m is not None:
            com = np.array(self.com_m, dtype=np.float64).reshape(3)
            if not np.all(np.isfinite(com)):
                raise ValueError(f"com_m must be finite, got {com.tolist()}")
            com.setflags(write=False)
            object.__setattr__(self, "com_m", com)
        if not 0 < self.max_tilt_deg < 90:
            raise ValueError(f"max_tilt_deg must be in (0, 90), got {self.max_tilt_deg}")
        object.__setattr__(self, "anchors_m", _as_points("anchors_m", self.anchors_m))
        object.__setattr__(self, "attachments_m", _as_points("attachments_m", self.attachments_m))
        if not (np.isfinite(self.base_mass_kg) and self.base_mass_kg > 0):
            raise ValueError(f"base_mass_kg must be > 0, got {self.base_mass_kg}")
        if not (0.0 <= self.min_tension_n < self.max_tension_n and np.isfinite(self.max_tension_n)):
            raise ValueError(
                f"need 0 <= min_tension_n < max_tension_n, got {self.min_tension_n}, {self.max_tension_n}"
            )
        if not (np.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m}")
        normals, offsets = _footprint_halfplanes(self.anchors_m[:, :2])
        if len(normals) < 3:
            raise ValueError(
                f"anchors_m must span a horizontal footprint (>= 3 non-collinear xy points), got {self.anchors_m.tolist()}"
            )
        # The footprint shrunk by the margin must not be empty: check its Chebyshev radius.
        centroid = self.anchors_m[:, :2].mean(axis=0)
        if np.min(normals @ centroid - offsets) <= self.margin_m:
            raise ValueError(f"margin_m {self.margin_m} m leaves no workspace inside the anchors' footprint")

    @property
    def weight_n(self) -> float:
        return self.base_mass_kg * GRAVITY_M_S2

    def with_com(self, com_m: np.ndarray) -> "CableRobotGeometry":
        """This geometry with the centre of mass at `com_m` (3,) base frame (e.g. the arm moved)."""
        return dataclasses.replace(self, com_m=np.asarray(com_m, dtype=np.float64))

    @property
    def body(self) -> statics.RigidBase:
        """The rigid-body model (needs `com_m`)."""
        return statics.RigidBase(self.anchors_m, self.attachments_m, self.base_mass_kg, self.com_m)

    @property
    def max_base_z_m(self) -> float:
        """Highest allowed base z: every attachment point `margin_m` below its anchor."""
        return float(np.min(self.anchors_m[:, 2] - self.attachments_m[:, 2]) - self.margin_m)


@dataclass(frozen=True, slots=True, eq=False)
class WorkspaceCheck:
    """Result of `check_workspace`.

    ok: the position is reachable. reason: "" when ok, else the violated limit in words.
    tensions_n: (4,) float64 cable tensions (N) of the static model (the feasible distribution
    when ok, the least-violating one when the tension limits fail), or None when a geometric
    limit failed first.
    """

    ok: bool
    reason: str
    tensions_n: np.ndarray | None


def _footprint_halfplanes(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of the anchors' xy as inward half-planes `normals @ q >= offsets`."""
    centroid = xy.mean(axis=0)
    order = np.argsort(np.arctan2(xy[:, 1] - centroid[1], xy[:, 0] - centroid[0]))
    pts = xy[order]
    normals, offsets = [], []
    for k in range(len(pts)):
        a, b = pts[k], pts[(k + 1) % len(pts)]
        edge = b - a
        length = float(np.hypot(*edge))
        if length < 1e-9:
            continue
        normal = np.array([-edge[1], edge[0]]) / length  # left normal: inward for CCW order
        offset = float(normal @ a)
        if normal @ centroid - offset <= 1e-9:  # collinear/degenerate edge
            continue
        normals.append(normal)
        offsets.append(offset)
    return np.array(normals).reshape(-1, 2), np.array(offsets)


def _interval_along(normals: np.ndarray, offsets: np.ndarray, axis: int, other: float) -> tuple[float, float]:
    """Allowed interval of coordinate `axis` given the other horizontal coordinate."""
    lo, hi = -np.inf, np.inf
    o = 1 - axis
    for normal, offset in zip(normals, offsets):
        if abs(normal[axis]) < 1e-12:
            continue
        bound = (offset - normal[o] * other) / normal[axis]
        if normal[axis] > 0:
            lo = max(lo, bound)
        else:
            hi = min(hi, bound)
    return lo, hi


def base_rotation(geom: CableRobotGeometry, base_xyz_m: np.ndarray, initial_rp_rad: np.ndarray | None = None) -> np.ndarray:
    """world_R_base (..., 3, 3) the base holds at position(s) (..., 3): the equilibrium roll and
    pitch (world yaw) for a tilting base, the identity for a level one. initial_rp_rad (..., 2):
    roll and pitch to start the solve from (a nearby position's)."""
    p = np.asarray(base_xyz_m, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"base_xyz_m must have shape (..., 3), got {p.shape}")
    if geom.com_m is None:
        return np.broadcast_to(np.eye(3), p.shape[:-1] + (3, 3)).copy()
    rp0 = None if initial_rp_rad is None else np.asarray(initial_rp_rad, dtype=np.float64).reshape(-1, 2)
    R, _, _ = statics.level_yaw_pose(geom.body, p.reshape(-1, 3), geom.com_m, rp0)
    return R.reshape(p.shape[:-1] + (3, 3))


def within_anchor_footprint(geom: CableRobotGeometry, base_xyz_m: np.ndarray) -> bool:
    """Is the base position's xy (3,) inside the anchors' horizontal footprint (no margin)?
    Outside it every cable pulls the base the same way: no equilibrium there means anything."""
    normals, offsets = _footprint_halfplanes(geom.anchors_m[:, :2])
    return bool(np.all(normals @ np.asarray(base_xyz_m, dtype=np.float64)[:2] >= offsets))


def cable_lengths_m(geom: CableRobotGeometry, base_xyz_m: np.ndarray) -> np.ndarray:
    """Cable lengths (m) for base position(s) `base_xyz_m` (..., 3) world frame -> (..., 4), at
    the orientation the base holds there (`base_rotation`)."""
    p = np.asarray(base_xyz_m, dtype=np.float64)
    R = base_rotation(geom, p)
    vectors = geom.anchors_m - (p[..., None, :] + np.einsum("...ij,kj->...ki", R, geom.attachments_m))
    return np.linalg.norm(vectors, axis=-1)


def cable_unit_vectors(geom: CableRobotGeometry, base_xyz_m: np.ndarray) -> np.ndarray:
    """(4, 3) unit vectors from each attachment point towards its anchor (world frame, level base)."""
    p = np.asarray(base_xyz_m, dtype=np.float64).reshape(3)
    vectors = geom.anchors_m - (p + geom.attachments_m)
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def _check_lengths(lengths_m: np.ndarray) -> np.ndarray:
    lengths = np.asarray(lengths_m, dtype=np.float64)
    if lengths.shape != (N_CABLES,) or not np.all(np.isfinite(lengths)) or np.any(lengths <= 0):
        raise ValueError(f"lengths_m must be 4 finite positive lengths, got {lengths.tolist()}")
    return lengths


def _centre_guess(geom: CableRobotGeometry, lengths: np.ndarray) -> np.ndarray:
    """Under the anchors' centroid, half way down: a level solve from here ends below the anchors."""
    x0 = geom.anchors_m.mean(axis=0) - geom.attachments_m.mean(axis=0)
    x0[2] = geom.max_base_z_m - 0.5 * float(np.mean(lengths))
    return x0


def level_start_m(geom: CableRobotGeometry, lengths_m: np.ndarray) -> np.ndarray:
    """Where to start the tilting base's statics for cable lengths (4,) m: the level base's
    position (3,) for them (the start under the anchors' centroid if that solve fails), a few cm
    from the settled pose; started far across the frame, the statics can stop with a taut cable
    wrongly left slack."""
    lengths = _check_lengths(lengths_m)
    x0 = _centre_guess(geom, lengths)
    level, _ = _level_solve(geom, lengths, x0)
    return level if np.all(np.isfinite(level)) else x0


def _initial_guess(geom: CableRobotGeometry, lengths: np.ndarray, initial_xyz_m) -> np.ndarray:
    """The caller's guess, else `level_start_m` for a tilting base, `_centre_guess` for a level one."""
    if initial_xyz_m is not None:
        return np.asarray(initial_xyz_m, dtype=np.float64).reshape(3).copy()
    return _centre_guess(geom, lengths) if geom.com_m is None else level_start_m(geom, lengths)


def base_pose_from_lengths(
    geom: CableRobotGeometry,
    lengths_m: np.ndarray,
    initial_xyz_m: np.ndarray | None = None,
    *,
    residual_tol_m: float = 0.005,
) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics: base position (3,) and world_R_base (3, 3) from the four cable lengths.

    A tilting base settles where its taut cables and gravity balance (`statics.settle`); a cable
    left more than `residual_tol_m` slack, like lengths that do not meet at a level pose, means
    a slipped cable or wrong home lengths and raises `LimitError` (the default 5 mm tolerates
    encoder noise and cable stretch).
    """
    lengths = _check_lengths(lengths_m)
    x0 = _initial_guess(geom, lengths, initial_xyz_m)
    if geom.com_m is None:
        return _level_position(geom, lengths, x0, residual_tol_m), np.eye(3)
    return _tilted_pose(geom, lengths, x0, residual_tol_m)


def _tilted_pose(geom: CableRobotGeometry, lengths: np.ndarray, x0: np.ndarray,
                 residual_tol_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The tilting base's settled pose for checked `lengths` from `x0` (`_initial_guess`; see
    `base_pose_from_lengths`)."""
    eq = statics.settle(geom.body, lengths[None], geom.com_m[None], x0[None])
    v, _ = statics.cable_vectors(geom.body, eq.p_m, eq.R)
    slack = lengths - np.linalg.norm(v[0], axis=-1)
    worst = float(np.max(slack))
    if not np.all(np.isfinite(eq.p_m)) or worst > residual_tol_m or eq.residual[0] > 1e-6:
        raise LimitError(
            f"cable lengths {np.round(lengths, 4).tolist()} m do not hold the base with every cable taut: "
            f"cable {int(np.argmax(slack))} is {worst * 1000:.3f} mm slack (> {residual_tol_m * 1000:.3f} mm)"
        )
    return eq.p_m[0], eq.R[0]


def base_position_from_lengths(
    geom: CableRobotGeometry,
    lengths_m: np.ndarray,
    initial_xyz_m: np.ndarray | None = None,
    *,
    residual_tol_m: float = 0.005,
) -> np.ndarray:
    """Forward kinematics: base position (3,) world frame (m) from the four cable lengths (m).

    Tilting base: the position of `base_pose_from_lengths`. Level base: least squares over the
    four length equations, started at `initial_xyz_m` (default: under the anchors' centroid, half
    way down) so it converges to the solution below the anchors; raises `LimitError` when the
    lengths do not meet at a point (largest residual > `residual_tol_m`).
    """
    lengths = _check_lengths(lengths_m)
    x0 = _initial_guess(geom, lengths, initial_xyz_m)
    if geom.com_m is not None:
        return _tilted_pose(geom, lengths, x0, residual_tol_m)[0]
    return _level_position(geom, lengths, x0, residual_tol_m)


def _level_solve(geom: CableRobotGeometry, lengths: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, float]:
    """Least squares over the four length equations of a level base from `x0`: the position
    (3,) and the largest residual (m)."""

    def residual(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(geom.anchors_m - (p + geom.attachments_m), axis=-1) - lengths

    def jacobian(p: np.ndarray) -> np.ndarray:
        return -cable_unit_vectors(geom, p)

    result = least_squares(residual, x0, jac=jacobian, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    return result.x, float(np.max(np.abs(result.fun)))


def _level_position(geom: CableRobotGeometry, lengths: np.ndarray, x0: np.ndarray, residual_tol_m: float) -> np.ndarray:
    """The level base's position for checked `lengths` (see `base_position_from_lengths`)."""
    p, worst = _level_solve(geom, lengths, x0)
    if not np.all(np.isfinite(p)) or worst > residual_tol_m:
        raise LimitError(
            f"cable lengths {np.round(lengths, 4).tolist()} m do not meet at one base position: "
            f"largest residual {worst * 1000:.3f} mm > {residual_tol_m * 1000:.3f} mm"
        )
    return p


def _rigid_tensions(geom: CableRobotGeometry, points: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Tilting base: the equilibrium tensions (N, 4) at positions (N, 3), one batched solve, and
    per position "" or the violated limit."""
    R, tensions, res = statics.level_yaw_pose(geom.body, points, geom.com_m)
    tilts = statics.tilt_deg(R)
    lo_t, hi_t = geom.min_tension_n, geom.max_tension_n
    reasons = []
    for t, tilt, r in zip(tensions, tilts, res):
        i, j = int(np.argmin(t)), int(np.argmax(t))
        if r > 1e-6:
            reasons.append("no tilted pose balances the base with four cables")
        elif tilt > geom.max_tilt_deg:
            reasons.append(f"the base would tilt {tilt:.1f} deg, above the {geom.max_tilt_deg:.1f} deg limit")
        elif t[i] < lo_t:
            reasons.append(f"cable {i} tension {t[i]:.1f} N below the {lo_t:.1f} N minimum")
        elif t[j] > hi_t:
            reasons.append(f"cable {j} tension {t[j]:.1f} N above the {hi_t:.1f} N maximum")
        else:
            reasons.append("")
    return tensions, reasons


def _tension_distribution(geom: CableRobotGeometry, base_xyz_m: np.ndarray) -> tuple[np.ndarray | None, str]:
    """Feasible tensions (4,) and "" or the least-violating tensions (or None) and the reason."""
    unit = cable_unit_vectors(geom, base_xyz_m)  # (4, 3)
    u_mat = unit.T  # (3, 4): columns are the cable directions
    wrench = np.array([0.0, 0.0, geom.weight_n])
    _, sing, vt = np.linalg.svd(u_mat)
    if sing[-1] < _RANK_TOL * max(sing[0], 1.0):
        return None, "the cable directions are degenerate (cannot support the base)"
    t_p = np.linalg.lstsq(u_mat, wrench, rcond=None)[0]
    null = vt[-1]
    lo_t, hi_t = geom.min_tension_n, geom.max_tension_n
    lam_lo, lam_hi = -np.inf, np.inf
    for i in range(N_CABLES):
        if abs(null[i]) < 1e-12:
            if not lo_t <= t_p[i] <= hi_t:
                lam_lo, lam_hi = np.inf, -np.inf
            continue
        a, b = (lo_t - t_p[i]) / null[i], (hi_t - t_p[i]) / null[i]
        lam_lo, lam_hi = max(lam_lo, min(a, b)), min(lam_hi, max(a, b))
    if lam_lo <= lam_hi:
        lam = float(np.clip(0.0, lam_lo, lam_hi))  # t_p is the min-norm solution: stay close to it
        return t_p + lam * null, ""
    # Infeasible: minimise the largest violation over lambda (max of lines, convex piecewise
    # linear; the optimum is at an intersection of two of its lines), report the worst cable.
    lines = [(0.0, 0.0)]
    for i in range(N_CABLES):
        lines.append((-null[i], lo_t - t_p[i]))  # violation below the minimum
        lines.append((null[i], t_p[i] - hi_t))  # violation above the maximum
    candidates = [0.0]
    for (a1, b1), (a2, b2) in itertools.combinations(lines, 2):
        if abs(a1 - a2) > 1e-12:
            candidates.append((b2 - b1) / (a1 - a2))
    cand = np.array(candidates)
    tens = t_p[None, :] + cand[:, None] * null[None, :]
    viol = np.maximum(lo_t - tens, tens - hi_t).max(axis=1)
    tensions = tens[int(np.argmin(viol))]
    below, above = lo_t - tensions, tensions - hi_t
    i = int(np.argmax(np.maximum(below, above)))
    if below[i] >= above[i]:
        reason = f"cable {i} tension {tensions[i]:.1f} N below the {lo_t:.1f} N minimum"
    else:
        reason = f"cable {i} tension {tensions[i]:.1f} N above the {hi_t:.1f} N maximum"
    return tensions, reason


def check_workspace(geom: CableRobotGeometry, base_xyz_m: np.ndarray) -> WorkspaceCheck:
    """Is base position `base_xyz_m` (3,) world frame reachable? Tests, in order: inside the
    anchors' horizontal footprint shrunk by `margin_m`, every attachment point at least
    `margin_m` below its anchor, and a feasible static tension distribution (for a tilting
    base: its equilibrium tilt within `max_tilt_deg` and its tensions within bounds)."""
    p = np.asarray(base_xyz_m, dtype=np.float64)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        return WorkspaceCheck(False, f"base position {p.tolist()} is not a finite 3-vector", None)
    return check_workspace_points(geom, p[None])[0]


def _geometric_reason(geom: CableRobotGeometry, normals: np.ndarray, offsets: np.ndarray, p: np.ndarray) -> str:
    """"" when p (3,) is inside the shrunk footprint and below the height limit, else why not."""
    for axis, label in ((0, "x"), (1, "y")):
        lo, hi = _interval_along(normals, offsets, axis, float(p[1 - axis]))
        if not lo <= p[axis] <= hi:
            if lo > hi:
                return f"{'xy'[1 - axis]} {p[1 - axis]:.2f} m outside the anchors' footprint"
            return f"{label} {p[axis]:.2f} m outside [{lo:.2f}, {hi:.2f}] m"
    z_max = geom.max_base_z_m
    if p[2] > z_max:
        return f"z {p[2]:.2f} m above the {z_max:.2f} m limit ({geom.margin_m:.2f} m below the anchors)"
    return ""


def check_workspace_points(geom: CableRobotGeometry, points_m: np.ndarray) -> tuple[WorkspaceCheck, ...]:
    """`check_workspace` of each of the finite positions `points_m` (N, 3), with the statics of
    every position inside the geometric limits solved in one batch (a path's samples)."""
    points = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    normals, offsets = _footprint_halfplanes(geom.anchors_m[:, :2])
    offsets = offsets + geom.margin_m
    reasons = [_geometric_reason(geom, normals, offsets, p) for p in points]
    inside = np.flatnonzero([r == "" for r in reasons])
    tensions: list[np.ndarray | None] = [None] * len(points)
    if len(inside) and geom.com_m is not None:
        batch, batch_reasons = _rigid_tensions(geom, points[inside])
        for k, i in enumerate(inside):
            tensions[i], reasons[i] = batch[k], batch_reasons[k]
    else:
        for i in inside:
            tensions[i], reasons[i] = _tension_distribution(geom, points[i])
    return tuple(WorkspaceCheck(r == "", r, t) for r, t in zip(reasons, tensions))


def require_reachable(geom: CableRobotGeometry, base_xyz_m: np.ndarray) -> WorkspaceCheck:
    """`check_workspace`, raising `LimitError` "target (x, y, z) m: <violated limit>" if not ok."""
    check = check_workspace(geom, base_xyz_m)
    if not check.ok:
        raise LimitError(f"target {format_xyz(base_xyz_m)} m: {check.reason}")
    return check
