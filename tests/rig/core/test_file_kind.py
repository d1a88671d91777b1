"""What a path that is no regular file is: one answer for the atomic writer, rig calibrate and rig frames."""

import os

from rig.core.file_kind import not_a_regular_file, special_kind


def test_each_kind_of_path_is_named(tmp_path):
    regular = tmp_path / "a.png"
    regular.write_bytes(b"x")
    (tmp_path / "link.png").symlink_to(regular)
    (tmp_path / "dangling.png").symlink_to(tmp_path / "card" / "a.png")
    (tmp_path / "loop.png").symlink_to(tmp_path / "loop.png")
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "dir").mkdir()
    got = {name: not_a_regular_file(tmp_path / name)
           for name in ("a.png", "link.png", "dangling.png", "loop.png", "fifo", "dir", "none")}
    assert got == {"a.png": None, "link.png": None,
                   "dangling.png": f"is a broken symbolic link (its target {tmp_path / 'card' / 'a.png'} is missing)",
                   "loop.png": "cannot be examined: Too many levels of symbolic links",
                   "fifo": "is a named pipe, not a regular file", "dir": "is a folder, not a regular file",
                   "none": "not found"}
    assert not_a_regular_file("/dev/null") == "is a character device, not a regular file"
    assert [special_kind(p) for p in (regular, tmp_path / "fifo", tmp_path / "dir", "/dev/null", tmp_path / "none")] == \
        [None, "a named pipe", "a folder", "a character device", None]
