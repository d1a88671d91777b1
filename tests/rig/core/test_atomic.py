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


def test_a_link_is_written_through_and_a_device_pipe_or_folder_is_refused(tmp_path):
    """`rig calibrate ... --out /dev/full` run as root replaced the device node with a YAML file,
    and --out link.yaml replaced the link with a file."""
    import os

    target = tmp_path / "real.yaml"
    target.write_text("old")
    link = tmp_path / "link.yaml"
    link.symlink_to(target)
    atomic_write_text(link, "new")
    assert link.is_symlink() and target.read_text() == "new"
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(OSError, match=rf"cannot write {fifo}: it is a named pipe, not a file"):
        atomic_write_text(fifo, "x")
    assert fifo.is_fifo()
    with pytest.raises(IsADirectoryError, match="it is a folder, not a file"):
        atomic_write_text(tmp_path, "x")
    with pytest.raises(OSError, match="cannot write /dev/null: it is a character device, not a file"):
        atomic_write_text("/dev/null", "x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.yaml", "pipe", "real.yaml"]  # no temporary left
