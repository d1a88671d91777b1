"""Reading a reconstruction's outputs: points.ply in the forms other tools write, and damaged
cameras.json, report.json and manifest.json as errors naming the file and the key."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner
from synthetic import tray_and_cylinder, write_recon

from rig.analysis.cloud import load_reconstruction
from rig.analysis.errors import AnalysisError
from rig.cli import main


@pytest.fixture()
def recon(tmp_path):
    pts, cols = tray_and_cylinder(np.random.default_rng(0), (1.2, 0.7, 0.0), 0.04, 0.05, n_plant=400, n_tray=500)
    return write_recon(tmp_path / "stack", pts, cols)


def _edit(path, change):
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


DAMAGE = {  # file, change, what the message must say
    "cameras null": ("cameras.json", lambda d: d.update(cameras=None), "cameras must be a list, got None"),
    "cameras a number": ("cameras.json", lambda d: d.update(cameras=5), "cameras must be a list, got 5"),
    "ragged pose": ("cameras.json", lambda d: d["cameras"][2].update(world_T_cam=[[1, 2], [3]]),
                    "cameras[2].world_T_cam must be a 4x4 matrix of numbers"),
    "text pose": ("cameras.json", lambda d: d["cameras"][0].update(world_T_cam="eye"),
                  "cameras[0].world_T_cam must be a 4x4 matrix of numbers"),
    "NaN pose": ("cameras.json", lambda d: d["cameras"][1]["world_T_cam"][0].__setitem__(3, float("nan")),
                 "cameras[1].world_T_cam has non-finite entries"),
    "priors as text": ("report.json", lambda d: d["input"].update(priors="false"),
                       "input: priors must be true or false, got 'false'"),
    "registration a list": ("report.json", lambda d: d.update(registration=[1]), "registration must be an object"),
    "two coordinates": ("../manifest.json", lambda d: d.update(plant_xyz_m=[1.2, 0.7]),
                        "plant_xyz_m must be three finite numbers"),
    "text coordinate": ("../manifest.json", lambda d: d.update(plant_xyz_m=["a", 0.7, 0]),
                        "plant_xyz_m must be three finite numbers"),
    "plant id a number": ("../manifest.json", lambda d: d.update(plant_id=7), "plant_id must be a string, got 7"),
}


@pytest.mark.parametrize("case", DAMAGE)
def test_a_damaged_json_is_an_error_naming_file_and_key(recon, case):
    name, change, message = DAMAGE[case]
    path = (recon / name).resolve()
    _edit(path, change)
    with pytest.raises(AnalysisError) as err:
        load_reconstruction(recon)
    assert str(err.value).startswith(str(path)) and message in str(err.value)


def test_the_cli_gives_one_line_and_status_2_for_a_damaged_report(recon):
    _edit(recon / "report.json", lambda d: d["input"].update(priors="no"))
    r = CliRunner().invoke(main, ["analyze", "plant", str(recon)])
    assert r.exit_code == 2 and (r.exception is None or isinstance(r.exception, SystemExit))
    assert r.output.strip().splitlines() == [f"rig: error: {recon / 'report.json'}: input: priors must be true or false, got 'no'"]
