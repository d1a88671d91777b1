"""Stack format: atomic writes, versioned manifest, completion marker, resume, errors."""

import json

import numpy as np
import pytest

from capture.errors import StackError
from capture.stack import COMPLETE, StackWriter, read_stack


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
    m = {"format": "rig-stack", "version": 1, "images": [{"index": 0, "file": "a", "world_T_cam": [[1, 0], [0, 1]]}]}
    (tmp_path / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(StackError, match=r"images\[0\].world_T_cam: expected shape \(4, 4\)"):
        read_stack(tmp_path)


def test_resume_detects_missing_image_file(tmp_path):
    w = StackWriter.create(tmp_path / "s", header())
    name = w.add_image(0, image(1), record())
    w.mark_incomplete("x")
    (tmp_path / "s" / name).unlink()
    with pytest.raises(StackError, match="missing on disk"):
        StackWriter.resume(tmp_path / "s")
