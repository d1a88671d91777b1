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
        cable: {anchors_m: [[0,0,1],[1,0,1],[1,1,1],[0,1,1]], attachments_m: [[0,0,0],[0,0,0],[0,0,0],[0,0,0]]}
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
