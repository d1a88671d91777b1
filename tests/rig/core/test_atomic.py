"""Atomic writes: a folder path blocked by a file is named, not the temporary file."""

import pytest

from rig.core.atomic import atomic_write_text


def test_a_file_in_the_folder_path_is_named(tmp_path):
    (tmp_path / "afile").write_text("x")
    target = tmp_path / "afile" / "sub" / "x.yaml"
    with pytest.raises(NotADirectoryError) as err:  # it said '[Errno 17] File exists: afile'
        atomic_write_text(target, "a")
    assert str(err.value) == f"[Errno 20] cannot write {target}: {tmp_path / 'afile'} is a file, not a folder"
    assert (tmp_path / "afile").read_text() == "x"
    atomic_write_text(tmp_path / "new" / "x.yaml", "a")  # missing folders are made
    assert (tmp_path / "new" / "x.yaml").read_text() == "a"
