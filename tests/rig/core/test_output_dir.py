"""Output folders swapped in whole: a carried file (the feature store) moves into the new folder
and survives the swap, and goes back to the old folder when the run fails."""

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
