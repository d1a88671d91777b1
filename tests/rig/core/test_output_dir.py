"""Output folders swapped in whole: a carried file (the feature store) moves into the new folder
and survives the swap, and goes back to the old folder when the run fails."""

import os
from pathlib import Path

import pytest

from rig.core.output_dir import OutputExistsError, replaced_dir


def test_carried_files_move_in_and_back_on_failure(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "features.db").write_bytes(b"store")
    (out / "features.db-wal").write_bytes(b"wal")
    (out / "report.json").write_text("old")
    with pytest.raises(OutputExistsError):
        with replaced_dir(out, force=False, carried=("features.db",)):
            pass
    with pytest.raises(RuntimeError):
        with replaced_dir(out, force=True, carried=("features.db",)) as tmp:
            assert (tmp / "features.db").read_bytes() == b"store" and not (out / "features.db").exists()
            raise RuntimeError("the run failed")
    assert (out / "features.db").read_bytes() == b"store" and (out / "features.db-wal").read_bytes() == b"wal"
    with replaced_dir(out, force=True, carried=("features.db",)) as tmp:
        (tmp / "features.db").write_bytes(b"store 2")
        (tmp / "report.json").write_text("new")
    assert (out / "features.db").read_bytes() == b"store 2" and (out / "report.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_swap_the_file_system_refuses_keeps_the_earlier_output_and_says_where_the_new_one_is(tmp_path, monkeypatch):
    """An --out that is a mount point (EBUSY) or on another file system (EXDEV) cannot be renamed:
    the whole run's result was left in a hidden folder beside an empty one, with only the errno."""
    import errno

    import rig.core.output_dir as output_dir

    target = tmp_path / "out"
    target.mkdir()
    (target / "old.txt").write_text("earlier")
    real_rename = os.rename

    def busy(src, dst):
        if Path(dst) == target and Path(src).name.startswith(".out.new-"):  # the new output's rename only
            raise OSError(errno.EBUSY, "Device or resource busy")
        real_rename(src, dst)

    monkeypatch.setattr(output_dir.os, "rename", busy)
    with pytest.raises(output_dir.OutputSwapError) as err:
        with output_dir.replaced_dir(target, force=True) as tmp:
            (tmp / "new.txt").write_text("new")
    assert f"could not replace {target} (Device or resource busy" in str(err.value)
    kept = Path(str(err.value).rsplit("it is in ", 1)[1])
    assert (kept / "new.txt").read_text() == "new"
    assert [p.name for p in target.iterdir()] == ["old.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["out", kept.name])  # no empty .out.old-* left


def test_messages_during_the_run_name_the_target_not_the_temporary_folder(tmp_path, caplog):
    """A damaged feature store was reported as '<parent>/.out.new-x1y2/features.db', a folder
    that is gone when the user reads the message."""
    import logging

    out = (tmp_path / "out").absolute()
    log = logging.getLogger("rig.test")
    with caplog.at_level(logging.INFO), replaced_dir(out, force=True) as tmp:
        log.warning("feature store %s is damaged: moved to %s", tmp / "features.db", tmp / "features.db.corrupt")
    log.warning("after the run: %s", tmp)
    assert caplog.messages == [f"feature store {out}/features.db is damaged: moved to {out}/features.db.corrupt",
                               f"after the run: {tmp}"]


def test_an_output_folder_that_is_or_holds_an_input_is_refused(tmp_path):
    """`rig reconstruct photos --out photos --force` swapped the photos' folder out and deleted it."""
    from rig.core.output_dir import OutputHoldsInputError, check_output_dir

    photos = tmp_path / "proj" / "photos"
    photos.mkdir(parents=True)
    (photos / "a.jpg").write_bytes(b"jpeg")
    for target, word in ((photos, "is"), (tmp_path / "proj", "holds"), (tmp_path / "proj" / ".." / "proj", "holds")):
        with pytest.raises(OutputHoldsInputError, match=rf"output folder {target} {word} the input {photos}: replacing it "
                                                        "would delete the input; choose another --out"):
            with replaced_dir(target, force=True, inputs=(photos,)):
                pass
    assert (photos / "a.jpg").read_bytes() == b"jpeg"
    assert check_output_dir(photos / "reconstruction", True, (photos,)) == photos / "reconstruction"  # inside: fine
    assert check_output_dir(tmp_path / "proj" / "photos2", True, (photos,)) == tmp_path / "proj" / "photos2"


@pytest.mark.parametrize("target", [".", "..", ""])
def test_the_current_folder_or_one_above_it_is_never_an_output(tmp_path, monkeypatch, target):
    """`rig frames v.mp4 --out . --force` (and --out '') replaced the whole working folder."""
    from rig.core.output_dir import OutputHoldsInputError

    work = tmp_path / "work"
    work.mkdir()
    (work / "notes.txt").write_text("important")
    monkeypatch.chdir(work)
    with pytest.raises(OutputHoldsInputError, match="the current folder|empty text"):
        with replaced_dir(target, force=True):
            pass
    assert (work / "notes.txt").read_text() == "important"


def test_an_output_that_cannot_be_made_is_named_not_its_temporary_folder(tmp_path):
    """--out afile/sub said '[Errno 17] File exists: afile'; a read-only parent named the
    '.frames.new-v2z29i98' folder the user never asked for."""
    (tmp_path / "afile").write_text("x")
    with pytest.raises(NotADirectoryError, match=rf"cannot write {tmp_path / 'afile' / 'sub'}: {tmp_path / 'afile'} "
                                                 "is a file, not a folder"):
        with replaced_dir(tmp_path / "afile" / "sub"):
            pass
