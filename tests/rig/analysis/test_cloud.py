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
    "plants a number": ("../manifest.json", lambda d: d["rig"].update(plants=5), "rig: plants must be a list of plants"),
    "a neighbour at ''": ("../manifest.json", lambda d: d["rig"]["plants"][1].update(xyz_m=""),
                          "rig.plants[1].xyz_m must be three finite numbers"),
    "a neighbour nowhere": ("../manifest.json", lambda d: d["rig"]["plants"][2].pop("xyz_m"),
                            "rig.plants[2]: plant 'plant3' has no xyz_m"),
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


def _write_ply(path, points, colours=None, dtype="u1", names=("red", "green", "blue"), text=False, byte_order="<",
               extra=()):
    from plyfile import PlyData, PlyElement

    fields = [(k, "f4") for k in "xyz"] + ([(k, dtype) for k in names] if colours is not None else []) + list(extra)
    vertex = np.zeros(points.shape[0], dtype=fields)
    for k, name in enumerate("xyz"):
        vertex[name] = points[:, k]
    for k, name in enumerate(names if colours is not None else ()):
        vertex[name] = colours[:, k]
    PlyData([PlyElement.describe(vertex, "vertex")], text=text, byte_order=byte_order).write(str(path))


RGB = np.array([[70, 140, 55], [105, 80, 55], [0, 255, 128], [255, 0, 1]], np.uint8)
FORMS = {  # how other tools write the same colours
    "uchar, ascii": dict(text=True),
    "uchar, big-endian": dict(byte_order=">"),
    "with alpha": dict(extra=[("alpha", "u1")]),
    "floats 0-1": dict(colours=RGB / 255.0, dtype="f4"),
    "floats 0-255": dict(colours=RGB.astype(np.float64), dtype="f8"),
    "16 bit": dict(colours=RGB.astype(np.uint16) * 257, dtype="u2"),
    "diffuse_red ...": dict(names=("diffuse_red", "diffuse_green", "diffuse_blue")),
}


@pytest.mark.parametrize("form", FORMS)
def test_ply_colours_in_other_tools_forms_read_as_8_bit(tmp_path, form):
    kwargs = {"colours": RGB, **FORMS[form]}
    _write_ply(tmp_path / "p.ply", np.arange(12, dtype=np.float64).reshape(4, 3), **kwargs)
    from rig.analysis.cloud import read_ply

    cloud, problems = read_ply(tmp_path / "p.ply")
    assert problems == () and cloud.colors_rgb.tolist() == RGB.tolist()


@pytest.mark.parametrize("colours, dtype, message", [
    (np.full((4, 3), 300.0), "f4", "go up to 300: neither 0-1, 0-255 nor 16-bit values"),
    (np.full((4, 3), -0.5), "f4", "include negative values"),
    (np.full((4, 3), np.nan), "f4", "include NaN or infinity"),
])
def test_ply_colours_of_no_known_range_are_an_error_naming_the_file(tmp_path, colours, dtype, message):
    from rig.analysis.cloud import read_ply

    _write_ply(tmp_path / "p.ply", np.zeros((4, 3)), colours, dtype)
    with pytest.raises(AnalysisError, match=f"{tmp_path / 'p.ply'}: vertex colours .*{message}"):
        read_ply(tmp_path / "p.ply")


def test_a_cloud_without_colours_or_with_non_finite_points_is_an_input_problem(recon):
    from plyfile import PlyData

    v = PlyData.read(str(recon / "points.ply"))["vertex"].data
    points = np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)
    points[::3, 2] = np.inf
    colours = np.column_stack([v["red"], v["green"], v["blue"]])
    _write_ply(recon / "points.ply", points, colours)
    r = CliRunner().invoke(main, ["analyze", "plant", str(recon)])
    assert r.exit_code == 3 and f"{len(points[::3])} of {len(points)} vertices have non-finite" in r.output
    assert load_reconstruction(recon).cloud.size == len(points) - len(points[::3])
    _write_ply(recon / "points.ply", points[1::3])
    r = CliRunner().invoke(main, ["analyze", "grass", str(recon)])
    assert r.exit_code == 2 and "no vegetation" in r.output and "points.ply: the vertices have no colours" in r.output


@pytest.mark.parametrize("properties, row, which", [
    ("property list uchar float x\nproperty float y\nproperty float z\n", "1 0.5 0 0", "x"),
    ("property float x\nproperty float y\nproperty float z\nproperty list uchar uchar red\nproperty uchar green\n"
     "property uchar blue\n", "0 0 0 1 5 6 7", "red"),
])
def test_a_list_where_a_coordinate_or_colour_belongs_is_an_error_naming_the_file(tmp_path, properties, row, which):
    """A list property ended the analysis in a ValueError / TypeError traceback."""
    from rig.analysis.cloud import read_ply

    path = tmp_path / "p.ply"
    path.write_text(f"ply\nformat ascii 1.0\nelement vertex 2\n{properties}end_header\n{row}\n{row}\n")
    with pytest.raises(AnalysisError, match=f"{path}: vertex properties {which} must be numbers, not lists"):
        read_ply(path)
