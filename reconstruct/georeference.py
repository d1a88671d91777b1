"""Position priors without orientations (GPS fixes): the reconstruction made without them is put
into the priors' frame by the similarity (scale, rotation, translation; Umeyama) that takes its
registered camera centres onto the tagged positions. A GPS fix does not say where the camera
pointed, so the priors choose the pairs and fix the frame, and the images decide the rest.

Centres along one line (a single straight strip) leave the rotation about that line to the fixes'
noise: the fit then turns the model about the line until the cameras' common direction across it
(a survey camera's view, which points down) points as it should (`_roll_about_line`), or reports
the roll undetermined. A fit whose median centre residual is far above the fixes' accuracy is
reported as such (`misfit`): a wrong fix or a wrong model, not a georeferenced one.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from reconstruct.backend import BackEndResult
from rig.core.errors import GeometryError
from rig.core.geometry import rot_axis_angle, umeyama_similarity

logger = logging.getLogger(__name__)

LINE_SPREAD_RATIO = 0.05  # centres whose spread across their line is below this share of the spread along it
LINE_SPREAD_SIGMAS = 2.0  # or whose RMS distance from it is within this many fix sigmas: the fixes' noise
MISFIT_SIGMAS = 3.0  # a median centre residual above this many fix sigmas is a misfit
MIN_CONSISTENCY = 0.5  # |mean of unit directions across the line| needed to choose the roll by it


def _similarity_T(scale: float, R: np.ndarray, t: np.ndarray):
    """world_T_cam -> the same camera in the target frame under x' = scale R x + t."""
    def moved(T: np.ndarray | None) -> np.ndarray | None:
        if T is None:
            return None
        out = np.eye(4)
        out[:3, :3] = R @ T[:3, :3]
        out[:3, 3] = scale * R @ T[:3, 3] + t
        return out
    return moved


def _line_axis(points: np.ndarray, sigma_m: float) -> np.ndarray | None:
    """(3,) unit direction of the line `points` (N, 3) lie along, or None when they spread across
    it by more than a share of its length and more than the fixes' noise (`sigma_m`): a 35 m strip
    under 3 m GPS noise leaves the turn about it to the noise as surely as a perfect line does."""
    sv, vt = np.linalg.svd(points - points.mean(axis=0), full_matrices=False)[1:]
    across_rms_m = float(np.hypot(sv[1], sv[2])) / np.sqrt(len(points))
    return vt[0] if sv[1] < LINE_SPREAD_RATIO * sv[0] or across_rms_m < LINE_SPREAD_SIGMAS * sigma_m else None


def _roll_about_line(world_T_cams: list[np.ndarray], axis: np.ndarray) -> tuple[np.ndarray | None, str]:
    """(3, 3) rotation about `axis` that turns the cameras' consistent direction across the line
    ((4, 4) poses in the target frame: the reversed optical axis, else image-up) as close to +z
    as a turn about the line allows; (None, why) when no direction is consistent across it."""
    T = np.asarray(world_T_cams, dtype=np.float64)
    for cue, direction in (("the cameras' reversed optical axis", -T[:, :3, 2]), ("the cameras' image-up", -T[:, :3, 1])):
        across = direction - np.outer(direction @ axis, axis)
        mean = across.mean(axis=0)
        if np.linalg.norm(mean) < MIN_CONSISTENCY:
            continue
        up = np.array([0.0, 0.0, 1.0]) - axis[2] * axis  # +z seen across the line
        if np.linalg.norm(up) < 1e-6:
            break  # a vertical line: nothing to turn
        a, b = mean / np.linalg.norm(mean), up / np.linalg.norm(up)
        angle = float(np.arctan2(np.dot(np.cross(a, b), axis), np.dot(a, b)))
        return rot_axis_angle(axis, angle), cue
    return None, "no camera direction is consistent across the line"


def georeference(back: BackEndResult, priors_world_T_cam: Sequence[np.ndarray], sigma_m: float) -> BackEndResult:
    """`back` moved into the priors' frame (its `georeference` report says how well the centres
    agree, within fixes of `sigma_m` metres); unchanged, with the reason, when fewer than 3
    non-collinear centres are registered."""
    reg = [k for k, T in enumerate(back.world_T_cams) if T is not None and k not in back.unregistered]
    est = np.array([back.world_T_cams[k][:3, 3] for k in reg]).reshape(-1, 3)
    tagged = np.array([priors_world_T_cam[k][:3, 3] for k in reg]).reshape(-1, 3)
    try:
        scale, R, t = umeyama_similarity(est, tagged)
    except GeometryError as exc:
        logger.warning("georeference: not applied: %s", exc)
        return replace(back, georeference={"applied": False, "reason": f"{len(reg)} registered cameras: {exc}"})
    section: dict = {"applied": True, "cameras": len(reg)}
    axis = _line_axis(tagged, sigma_m)
    if axis is not None:  # x' = Q (scale R x + t - c) + c: a turn Q about the line through c
        c = tagged.mean(axis=0)
        Q, cue = _roll_about_line([_similarity_T(scale, R, t)(back.world_T_cams[k]) for k in reg], axis)
        section["along_one_line"] = True
        section["roll_about_line"] = cue if Q is not None else f"undetermined: {cue}"
        if Q is not None:
            R, t = Q @ R, Q @ (t - c) + c
    moved = _similarity_T(scale, R, t)
    poses = tuple(moved(T) for T in back.world_T_cams)
    landmarks = replace(back.landmarks, points_world=scale * back.landmarks.points_world @ R.T + t)
    residual = np.linalg.norm(np.array([poses[k][:3, 3] for k in reg]) - tagged, axis=1)
    section.update({"scale": float(scale), "centre_residual_median_m": float(np.median(residual)),
                    "centre_residual_max_m": float(residual.max()), "fix_sigma_m": float(sigma_m)})
    if section["centre_residual_median_m"] > MISFIT_SIGMAS * sigma_m:
        section["misfit"] = (f"the median camera centre is {section['centre_residual_median_m']:.1f} m from its GPS fix, "
                             f"more than {MISFIT_SIGMAS:g} x the fixes' {sigma_m:g} m: a fix or the model is wrong")
    logger.info("georeference: %d cameras onto their position priors, median residual %.3f m", len(reg),
                section["centre_residual_median_m"])
    return replace(back, world_T_cams=poses, landmarks=landmarks,
                   initial_world_T_cams=tuple(moved(T) for T in back.initial_world_T_cams),
                   initial_points_world=scale * back.initial_points_world @ R.T + t, georeference=section)
