"""The tilting base on the simulated rig: the tags carry the tilt and are compared with the
simulator's hidden truth (its own centre of mass and anchors, not the rig file's), with and
without the inclinometer; on circle15deg the reconstruction keeps its shape error."""

import dataclasses

import numpy as np
import pytest

from capture.simulated import capture_sim_stack
from capture.stack import read_stack
from rig.core.geometry import rotation_angle_deg, umeyama_similarity
from rig.devices.cable.statics import tilt_deg
from rig.devices.config import ImuConfig, default_rig_config

HIDDEN = dict(true_com_offset_m=(0.02, 0.01, -0.02),  # 3 cm
              true_anchor_offsets_m=((0, 0, 0), (0, 0, 0), (0.006, -0.008, 0.0), (0, 0, 0)))  # 1 cm
SMALL_PLAN = "name: small\nsector_deg: 90\nshots: [[0.12, 0.05], [0.22, 0.03]]\n"


def hidden_config(imu=None, **sim):
    cfg = default_rig_config()
    return dataclasses.replace(cfg, imu=imu, sim=dataclasses.replace(cfg.sim, time_scale=400.0, **HIDDEN, **sim))


def tag_errors(stack):
    """Per shot: tag centre error (m) and rotation error (deg) against the true rendering pose,
    and the rotation error a level-base tag would have."""
    images = read_stack(stack.path).images
    pos, rot, level = [], [], []
    for im in images:
        G = stack.truth_world_T_cam[im.index]
        pos.append(np.linalg.norm(im.world_T_cam[:3, 3] - G[:3, 3]))
        rot.append(rotation_angle_deg(im.world_T_cam[:3, :3], G[:3, :3]))
        R_base = np.array(im.record["world_R_base"])
        level.append(rotation_angle_deg(R_base.T @ im.world_T_cam[:3, :3], G[:3, :3]))  # the tag untilted
    return images, np.array(pos), np.array(rot), np.array(level)


def test_tags_carry_the_tilt_and_are_as_wrong_as_the_hidden_parameters_make_them(tmp_path):
    plan = tmp_path / "small.yaml"
    plan.write_text(SMALL_PLAN)
    stack = capture_sim_stack(hidden_config(), str(plan), tmp_path / "s")
    images, pos, rot, level = tag_errors(stack)
    assert {im.record["tilt_source"] for im in images} == {"model"}
    tilts = [float(tilt_deg(np.array(im.record["world_R_base"]))) for im in images]
    assert min(tilts) > 5.0 and max(tilts) < 20.0, tilts
    # a level-base tag is off by the whole tilt; the statics' tag only by what the hidden
    # centre of mass and anchor change (the tilt moves ~1 deg per cm of centre of mass)
    assert np.median(level) > 10.0 and np.all(level > 4.0), level
    assert np.all(rot < 6.0) and np.median(rot) < 0.5 * np.median(level), (rot, level)
    assert np.median(pos) > 0.001 and pos.max() < 0.015, pos  # the hidden parameters are visible
    # each tag states the uncertainty its model has (the centre of mass known to 2 cm per axis):
    # wider than the encoders' 5 mm / 0.5 deg, and covering the hidden parameters' error
    sig_pos, sig_rot = prior_sigmas(images)
    assert np.all(sig_rot > 2.0) and np.all(sig_pos > 0.005), (sig_pos, sig_rot)
    assert np.all(rot < 3.0 * sig_rot) and np.all(pos < 3.0 * sig_pos), (rot / sig_rot, pos / sig_pos)


def prior_sigmas(images):
    """Per shot: the tag's own (position m, rotation deg) prior sigmas from the manifest."""
    s = np.array([[im.record["pose_prior_sigmas"]["position_m"], im.record["pose_prior_sigmas"]["rotation_deg"]]
                  for im in images])
    return s[:, 0], s[:, 1]


def test_inclinometer_tilt_replaces_the_models(tmp_path):
    plan = tmp_path / "small.yaml"
    plan.write_text(SMALL_PLAN)
    stack = capture_sim_stack(hidden_config(imu=ImuConfig(), imu_noise_deg=0.02), str(plan), tmp_path / "s")
    images, pos, rot, _ = tag_errors(stack)
    assert {im.record["tilt_source"] for im in images} == {"imu:witmotion"}
    model_only = capture_sim_stack(hidden_config(), str(plan), tmp_path / "m")
    _, _, rot_model, _ = tag_errors(model_only)
    # the sensor measures the true roll and pitch: what is left is the model's yaw error
    # the sensor measures the true roll and pitch: the tag's vertical is the true one; the model's
    # heading error is left (the hidden anchor and centre of mass twist the base by ~2 deg), and
    # through the tilt it turns the direction the base leans
    assert np.max(vertical_errors_deg(stack)) < 0.1, vertical_errors_deg(stack)
    assert np.median(vertical_errors_deg(model_only)) > 1.0
    assert np.median(rot) < 0.5 * np.median(rot_model), (rot, rot_model)
    # the measured tilt leaves only the heading to the model: its tags state a tighter rotation
    imu_pos, imu_rot = prior_sigmas(images)
    _, model_rot = prior_sigmas(read_stack(model_only.path).images)
    assert np.median(imu_rot) < 0.5 * np.median(model_rot) and np.all(rot < 3.0 * imu_rot), (imu_rot, model_rot, rot)
    assert np.all(pos < 3.0 * imu_pos), (pos, imu_pos)


def vertical_errors_deg(stack):
    """Angle (deg) between the tagged and the true vertical in the base frame (world_R_base^T z,
    what an inclinometer measures whatever the heading) per shot; the true base orientation from
    the true camera pose and the arm's exact chain, world_R_cam = world_R_base base_R_cam."""
    out = []
    for im in read_stack(stack.path).images:
        R_base = np.array(im.record["world_R_base"])
        base_R_cam = R_base.T @ im.world_T_cam[:3, :3]
        true_R_base = stack.truth_world_T_cam[im.index][:3, :3] @ base_R_cam.T
        out.append(np.degrees(np.arccos(np.clip(R_base[2] @ true_R_base[2], -1.0, 1.0))))
    return np.array(out)


@pytest.mark.slow
def test_circle15deg_with_hidden_parameters_keeps_the_reconstruction_shape(tmp_path):
    from reconstruct.config import ImagesConfig, PipelineConfig
    from reconstruct.inputs import load_dataset
    from reconstruct.pipeline import reconstruct

    stack = capture_sim_stack(hidden_config(), "circle15deg", tmp_path / "s")
    images, pos, rot, level = tag_errors(stack)
    assert len(images) == 120 and np.median(level) > 10.0 and np.all(level > 4.0), level  # a level tag is off by the tilt
    assert 0.002 < np.median(pos) < 0.010 and np.median(rot) < 6.0, (np.median(pos), np.median(rot))
    result = reconstruct(load_dataset(stack.path), PipelineConfig(workers=2, images=ImagesConfig(max_image_px=None),
                                                                 write_outputs=False))
    index_of = {im.file.rsplit("/", 1)[-1]: im.index for im in images}
    reg = result.model.registered
    est = np.array([result.model.world_T_cams[i][:3, 3] for i in reg])
    gt = np.array([stack.truth_world_T_cam[index_of[result.model.image_names[i]]][:3, 3] for i in reg])
    s, R, t = umeyama_similarity(est, gt)
    shape = np.linalg.norm(s * est @ R.T + t - gt, axis=1)
    assert len(reg) == 120 and np.median(shape) < 0.001, (len(reg), np.median(shape))
