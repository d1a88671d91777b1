"""The rig file: the shipped sim rig loads; malformed files name file, key, line and expectation."""

import textwrap

import pytest

from rig.devices.config import default_rig_config, load_rig_config
from rig.core.errors import ConfigError

from importlib import resources


def sim_rig_text() -> str:
    return resources.files("rig.devices.presets").joinpath("sim_rig.yaml").read_text()


def test_default_rig_is_the_simulated_rig():
    cfg = default_rig_config()
    assert cfg.cable.backend.kind == "sim" and cfg.arm.backend.kind == "sim" and cfg.camera.backend.kind == "sim"
    assert [j.id for j in cfg.arm.joints] == [1, 2]
    assert cfg.camera_intrinsics().K[0, 0] == 560.0
    assert len(cfg.plants) == 3


def write(tmp_path, text):
    p = tmp_path / "rig.yaml"
    p.write_text(text)
    return p


def test_copied_file_loads(tmp_path):
    cfg = load_rig_config(write(tmp_path, sim_rig_text()))
    assert cfg.source.endswith("rig.yaml")


def test_unknown_key_named_with_line(tmp_path):
    text = sim_rig_text().replace("  drum_radius_m: 0.02", "  drum_radius_m: 0.02\n  drum_radus_mm: 20")
    line = text.splitlines().index("  drum_radus_mm: 20") + 1
    with pytest.raises(ConfigError) as e:
        load_rig_config(write(tmp_path, text))
    msg = str(e.value)
    assert "rig.yaml" in msg and "cable.drum_radus_mm" in msg and f"line {line}" in msg and "unknown key" in msg


def test_wrong_type_names_expected(tmp_path):
    text = sim_rig_text().replace("base_mass_kg: 2.0", "base_mass_kg: heavy")
    with pytest.raises(ConfigError, match=r"cable.base_mass_kg \(line \d+\): expected a number, got 'heavy'"):
        load_rig_config(write(tmp_path, text))


def test_wrong_vector_length(tmp_path):
    text = sim_rig_text().replace("- [2.4, 0.0, 1.5]", "- [2.4, 0.0]")
    with pytest.raises(ConfigError, match=r"cable.anchors_m\[1\].*expected a list of 3 items, got 2"):
        load_rig_config(write(tmp_path, text))


def test_missing_required_key(tmp_path):
    text = textwrap.dedent(
        """\
        name: x
        cable: {anchors_m: [[0,0,1],[1,0,1],[1,1,1],[0,1,1]], attachments_m: [[0,0,0],[0,0,0],[0,0,0],[0,0,0]], home_xyz_m: [0.5, 0.5, 0.5]}
        camera: {K: [[1,0,0],[0,1,0],[0,0,1]]}
        plants: [{id: a, xyz_m: [0, 0, 0]}]
        """
    )
    with pytest.raises(ConfigError, match="missing required key 'arm'"):
        load_rig_config(write(tmp_path, text))


def test_semantic_check_named(tmp_path):
    text = sim_rig_text().replace("limits_deg: [-30, 100]", "limits_deg: [100, -30]")
    with pytest.raises(ConfigError, match=r"arm.joints\[1\].*joint 'tilt': limits_deg"):
        load_rig_config(write(tmp_path, text))


def test_yaml_syntax_error_has_line(tmp_path):
    with pytest.raises(ConfigError, match=r"rig.yaml: line 2, column \d+: invalid YAML"):
        load_rig_config(write(tmp_path, "name: x\ncable: a: b\n"))


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_rig_config(tmp_path / "nope.yaml")


def test_duplicate_key(tmp_path):
    with pytest.raises(ConfigError, match="duplicate key 'name'"):
        load_rig_config(write(tmp_path, "name: a\nname: b\n"))


def test_winch_firmware_block_and_feed_hold_stopping_distance_within_the_margin(tmp_path):
    fw = default_rig_config().cable.firmware
    assert (fw.accel_mm_s2, fw.homing_pulloff_mm, fw.force_set_origin, fw.soft_limits) == (200.0, 1.0, False, False)
    assert fw.stopping_distance_m(0.10) == pytest.approx(0.025)  # 100 mm/s of cable at 200 mm/s^2
    # a controller that brakes too gently for the margin is refused, naming the numbers
    text = sim_rig_text().replace("    accel_mm_s2: 200\n", "    accel_mm_s2: 50\n")
    line = text.splitlines().index("  firmware:") + 1  # the error points at the block it names
    with pytest.raises(ConfigError, match=rf"cable.firmware \(line {line}\): firmware.accel_mm_s2 50: a feed hold at "
                                          r"max_speed_m_s 0.1 runs on 100.0 mm, more than margin_m 0.05 m"):
        load_rig_config(write(tmp_path, text))


@pytest.mark.parametrize("old, new, message", [
    ("settle_s: 0.2", "settle_s: -5", r"capture.settle_s \(line \d+\): settle_s must be >= 0 s, got -5.0"),
    ("- [560.0, 0.0, 319.5]", "- [0.0, 0.0, 319.5]", r"camera.K \(line \d+\): K must be \[\[fx, s, cx\], \[0, fy, cy\], \[0, 0, 1\]\] with fx, fy > 0"),
    ("- [0.0, 0.0, 1.0]", "- [0.0, 0.0, 2.0]", r"camera.K \(line \d+\): K must be"),
    # passed config check, then ended the capture in 'expected non-negative integer' / 'Maximum allowed size exceeded'
    ("  seed: 0", "  seed: -1", r"sim.seed \(line \d+\): seed must be >= 0"),
    ("- [560.0, 0.0, 319.5]", "- [560.0, 0.0, -319.5]", r"camera.K \(line \d+\): K's principal point \(-319.5, 239.5\) px"),
    ("  segment_m: 0.02", "  segment_m: 1.0e-300", r"cable.segment_m \(line \d+\): segment_m must be in \[0.001, 1\] m"),
])
def test_capture_and_camera_values_that_would_fail_a_capture_are_refused(tmp_path, old, new, message):
    """A negative settle time passed `rig config check` and ended the capture in a traceback
    (time.sleep), fx = 0 in the renderer's NaN pixels: both are refused where they are written."""
    text = sim_rig_text()
    assert old in text
    with pytest.raises(ConfigError, match=message):
        load_rig_config(write(tmp_path, text.replace(old, new, 1)))


def test_both_intrinsics_sources_are_refused(tmp_path):
    text = sim_rig_text().replace("  K:\n", "  intrinsics_file: cam.yaml\n  K:\n", 1)
    with pytest.raises(ConfigError, match=r"camera: give 'K' \(and 'dist'\) or 'intrinsics_file', not both"):
        load_rig_config(write(tmp_path, text))


@pytest.mark.parametrize("old, new, message", [
    ("anchors_m:", None, r"cable.anchors_m \(line \d+\): anchors_m must span a horizontal footprint"),
    ("home_xyz_m: [1.2, 0.7, 0.6]", "home_xyz_m: [9.0, 0.7, 0.6]",
     r"cable.home_xyz_m \(line \d+\): home_xyz_m \[9.0, 0.7, 0.6\] is outside the anchors' footprint"),
])
def test_cable_geometry_that_no_capture_could_use_is_refused_by_key(tmp_path, old, new, message):
    """Anchors on one line were a ValueError traceback in every command; a parking position outside
    the frame passed `rig config check` and failed the capture with a slack cable."""
    text = sim_rig_text()
    if new is None:  # every anchor at x = 0: collinear in plan
        import yaml

        data = yaml.safe_load(text)
        data["cable"]["anchors_m"] = [[0.0, y, 1.2] for y in (0.0, 0.5, 1.0, 1.4)]
        text = yaml.safe_dump(data, sort_keys=False)
    else:
        assert old in text
        text = text.replace(old, new, 1)
    with pytest.raises(ConfigError, match=message):
        load_rig_config(write(tmp_path, text))


def test_a_negative_base_mass_is_named_before_the_arm_comparison(tmp_path):
    text = sim_rig_text()
    assert "base_mass_kg: 2.0" in text
    with pytest.raises(ConfigError, match=r"cable.base_mass_kg \(line \d+\): base_mass_kg must be > 0, got -2.0"):
        load_rig_config(write(tmp_path, text.replace("base_mass_kg: 2.0", "base_mass_kg: -2.0", 1)))
