"""Stack format: atomic writes, versioned manifest, completion marker, resume, errors."""

import json
import os
import stat

import numpy as np
import pytest

from capture.errors import StackError
from capture.stack import COMPLETE, StackWriter, read_stack
from capture.stack_header import StackHeader


def header(n=3):
    return {"stack_id": "s", "plant_id": "p", "plan": {"name": "t", "params": {}, "shots": [{"index": i} for i in range(n)]},
            "camera": {"K": np.eye(3).tolist(), "dist": [0.0] * 5, "width_px": 8, "height_px": 6}}


def record():
    return {"world_T_cam": np.eye(4).tolist(), "world_T_cam_source": "encoders", "world_T_cam_commanded": np.eye(4).tolist()}


def image(v):
    return np.full((6, 8, 3), v, np.uint8)


def test_write_read_complete(tmp_path):
    w = StackWriter.create(tmp_path / "s", header())
    for i in range(3):
        w.add_image(i, image(i * 10), record())
    assert not (tmp_path / "s" / COMPLETE).exists()
    w.mark_complete()
    st = read_stack(tmp_path / "s")
    assert st.complete and [im.index for im in st.images] == [0, 1, 2]
    assert st.manifest["format"] == "rig-stack" and st.manifest["version"] == 1
    import cv2

    assert int(cv2.imread(str(st.image_path(st.images[2])))[0, 0, 0]) == 20
    assert not list((tmp_path / "s").glob("**/*.tmp"))


def test_incomplete_then_resume_no_duplicates(tmp_path):
    w = StackWriter.create(tmp_path / "s", header())
    w.add_image(0, image(1), record())
    w.mark_incomplete("servo 2 did not answer")
    st = read_stack(tmp_path / "s")
    assert st.status == "incomplete" and st.manifest["incomplete_reason"] == "servo 2 did not answer"
    with pytest.raises(StackError, match="too few|cannot mark complete"):
        w.mark_complete()
    w2 = StackWriter.resume(tmp_path / "s")
    assert w2.done_indices == {0}
    with pytest.raises(StackError, match="already in the stack"):
        w2.add_image(0, image(1), record())
    w2.add_image(1, image(1), record())
    w2.add_image(2, image(1), record())
    w2.mark_complete()
    with pytest.raises(StackError, match="already complete"):
        StackWriter.resume(tmp_path / "s")


def test_create_refuses_non_empty(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "x").write_text("x")
    with pytest.raises(StackError, match="not empty"):
        StackWriter.create(tmp_path / "s", header())


def test_read_errors(tmp_path):
    with pytest.raises(StackError, match="not a stack"):
        read_stack(tmp_path)
    (tmp_path / "manifest.json").write_text("{broken")
    with pytest.raises(StackError, match="cannot read manifest"):
        read_stack(tmp_path)
    m = {"format": "rig-stack", "version": 2}
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(StackError, match="version 2 not supported"):
        read_stack(tmp_path)
    m = {"format": "rig-stack", "version": 1, "status": "in_progress", "images": [{"index": 0, "file": "a", "world_T_cam": [[1, 0], [0, 1]]}]}
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(StackError, match=r"images\[0\].world_T_cam: expected shape \(4, 4\)"):
        read_stack(tmp_path)
    m["images"] = [{"index": 0, "file": "a", "world_T_cam": np.eye(4).tolist(),
                    "pose_prior_sigmas": {"position_m": 0.006, "rotation_deg": -1}}]
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(StackError, match=r"images\[0\]: pose_prior_sigmas.rotation_deg must be > 0, got -1"):
        read_stack(tmp_path)


@pytest.mark.parametrize("change, message", [
    (lambda m: [], r"manifest.json: expected a JSON object, got list"),
    (lambda m: {**m, "images": "x"}, r"manifest.json: images: expected a list, got 'x'"),
    (lambda m: {**m, "images": [{**m["images"][0], "index": "two"}]}, r"images\[0\].index: expected an integer shot index, got 'two'"),
    (lambda m: {**m, "images": [5]}, r"images\[0\]: expected an object, got 5"),
    (lambda m: {**m, "plan": {**m["plan"], "shots": None}}, r"plan.shots: expected a list, got None"),
    (lambda m: {**m, "rig": "x"}, r"manifest.json: rig: expected an object or null, got 'x'"),
    (lambda m: {**m, "created_utc": 12345}, r"manifest.json: created_utc: expected a string, got 12345"),
    (lambda m: {**m, "plant_id": ["a"]}, r"manifest.json: plant_id: expected a string or null, got \['a'\]"),
    (lambda m: {**m, "status": "done"}, r"manifest.json: status: expected one of in_progress, incomplete, complete"),
    (lambda m: {**m, "pose_prior_sigmas": {"position_m": "x", "rotation_deg": 1}}, r"pose_prior_sigmas.position_m must be > 0, got 'x'"),
])
def test_a_hand_edited_manifest_is_refused_by_key(tmp_path, change, message):
    w = StackWriter.create(tmp_path / "s", header())
    w.add_image(0, image(1), record())
    manifest = json.loads((tmp_path / "s" / "manifest.json").read_text())
    read_stack(tmp_path / "s")
    (tmp_path / "s" / "manifest.json").write_text(json.dumps(change(manifest)))
    with pytest.raises(StackError, match=message):
        read_stack(tmp_path / "s")


def test_an_images_own_prior_sigmas_are_read(tmp_path):
    w = StackWriter.create(tmp_path / "s", header())
    w.add_image(0, image(1), {**record(), "pose_prior_sigmas": {"position_m": 0.006, "rotation_deg": 3.2}})
    w.add_image(1, image(2), record())
    first, second = read_stack(tmp_path / "s").images
    assert first.prior_sigmas == (0.006, 3.2) and second.prior_sigmas is None


def test_resume_detects_missing_image_file(tmp_path):
    w = StackWriter.create(tmp_path / "s", header())
    name = w.add_image(0, image(1), record())
    w.mark_incomplete("x")
    (tmp_path / "s" / name).unlink()
    with pytest.raises(StackError, match="missing on disk"):
        StackWriter.resume(tmp_path / "s")


def test_files_get_the_umask_mode_not_mkstemp_private(tmp_path):
    old = os.umask(0o022)
    try:
        w = StackWriter.create(tmp_path / "s", header(1))
        name = w.add_image(0, image(3), record())
        w.mark_complete()
    finally:
        os.umask(old)
    for rel in ("manifest.json", name, COMPLETE):
        assert stat.S_IMODE((tmp_path / "s" / rel).stat().st_mode) == 0o644, rel


def test_imported_stack_without_camera_and_add_file(tmp_path):
    src = tmp_path / "photo.JPG"
    src.write_bytes(b"\xff\xd8 not decoded by the writer")
    h = StackHeader(stack_id="imp", plant_id=None, plan={"name": "import", "params": {}, "shots": [{"index": 0}]},
                    rig={"imported_from": "test"}, image_size_px=(40, 30), estimate_mount_offset=True,
                    extra={"geo_origin": {"lat_deg": 52.0}})
    w = StackWriter.create(tmp_path / "s", h)
    name = w.add_file(0, src, record())
    w.mark_complete()
    st = read_stack(tmp_path / "s")
    assert name == "images/0000.jpg" and (tmp_path / "s" / name).read_bytes() == src.read_bytes()
    m = st.manifest
    assert "camera" not in m and m["image_size_px"] == {"width_px": 40, "height_px": 30}
    assert m["estimate_mount_offset"] is True and m["geo_origin"] == {"lat_deg": 52.0} and st.complete
    with pytest.raises(StackError, match="image file missing"):
        StackWriter.create(tmp_path / "t", header(1)).add_file(0, tmp_path / "nope.jpg", record())


@pytest.mark.parametrize("change,message", [
    ({"status": "complete"}, "status are written by the stack writer"),
    ({"plan": {"name": "t", "shots": [{}]}}, "plan.shots must be a list of planned shots, each with an 'index'"),
    ({"camera": {"K": [[1, 0], [0, 1]], "dist": [0] * 5, "width_px": 8, "height_px": 6}}, r"camera.K: expected a finite array of shape \(3, 3\)"),
    ({"camera": {"K": np.eye(3).tolist(), "dist": [0] * 5, "width_px": 0, "height_px": 6}}, "camera.width_px: expected a positive integer"),
    ({"pose_prior_sigmas": {"position_m": 0.01}}, "pose_prior_sigmas.rotation_deg must be > 0"),
    ({"image_size_px": {"width_px": 8, "height_px": 6}}, "image_size_px is for stacks without a camera section"),
    ({"camera": None, "image_size_px": [8, 6]}, r"image_size_px must be \{width_px, height_px\}"),
])
def test_bad_header_refused_before_anything_is_written(tmp_path, change, message):
    with pytest.raises(StackError, match=message):
        StackWriter.create(tmp_path / "s", {**header(), **change})
    assert not (tmp_path / "s").exists()
