"""Output folders that are never mixed or lost silently: a command writes into a fresh folder
beside the target and swaps it in when it is done.

`replaced_dir(target, force)` refuses a non-empty `target` unless `force`; it yields a temporary
folder in the target's parent (same file system, so the swap is a rename), and on success moves
an existing target aside, renames the new folder into place, fsyncs the parent and deletes the
old one. On an error or an interrupt the temporary folder is deleted and the target is untouched.
`carried` names files of the old target the new run keeps working on (a feature store): they are
moved into the temporary folder first and moved back if the run fails. While the block runs,
log messages that name the temporary folder name the target instead, where the files will be.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from rig.core.atomic import creation_error, fsync_directory, umask_mode
from rig.core.errors import RigError


class OutputExistsError(FileExistsError, RigError):
    """An output folder already holds files and replacing it was not asked for."""


class OutputSwapError(OSError, RigError):
    """The finished output could not be renamed into place (the target is a mount point, on
    another file system, or immutable); the message says where the output is."""


def is_nonempty_dir(path: Path) -> bool:
    """True when `path` is a directory with at least one entry."""
    return path.is_dir() and any(path.iterdir())


class OutputHoldsInputError(ValueError, RigError):
    """The output folder is an input, the current folder, or holds one of them: replacing the
    folder would delete it."""


def check_output_dir(target: str | os.PathLike[str], force: bool,
                     inputs: Sequence[str | os.PathLike[str]] = ()) -> Path:
    """`target` as a Path, after refusing a non-empty folder (without `force`), a file, a folder
    that is one of `inputs` or holds one (its swap would delete what the run reads), and the
    current folder or one above it."""
    if not str(target):
        raise OutputHoldsInputError("the output folder is empty text: give a folder name")
    path = Path(target)
    here = path.resolve()
    for source in inputs:
        read = Path(source).resolve()
        if here == read or here in read.parents:
            raise OutputHoldsInputError(f"output folder {path} {'is' if here == read else 'holds'} "
                                        f"the input {source}: replacing it would delete the input; choose another --out")
    cwd = Path.cwd().resolve()
    if here == cwd or here in cwd.parents:  # its swap would take the shell's folder away
        raise OutputHoldsInputError(f"output folder {path} {'is' if here == cwd else 'holds'} the current folder "
                                    f"{cwd}: choose a folder inside it")
    if path.exists() and not path.is_dir():
        raise OutputExistsError(f"{path} exists and is not a folder")
    if is_nonempty_dir(path) and not force:
        n = sum(1 for _ in path.iterdir())
        raise OutputExistsError(f"output folder {path} is not empty ({n} entries): choose another --out, "
                                "or add --force to replace it")
    return path


class _NamedAsTarget(logging.Filter):
    """Rewrites a record's message so that the temporary folder's path reads as the target's."""

    def __init__(self, tmp: Path, target: Path):
        super().__init__()
        self.tmp, self.target = str(tmp), str(target)

    def filter(self, record: logging.LogRecord) -> bool:
        try:
            message = record.getMessage()
        except Exception:  # noqa: BLE001 - a malformed call is the handler's to report, as without the filter
            return True
        if self.tmp in message:
            record.msg, record.args = message.replace(self.tmp, self.target), None
        return True


@contextmanager
def _naming_target(tmp: Path, target: Path) -> Iterator[None]:
    """Install `_NamedAsTarget` on the root logger's handlers for the block."""
    handlers = list(logging.getLogger().handlers)
    named = _NamedAsTarget(tmp, target)
    for handler in handlers:
        handler.addFilter(named)
    try:
        yield
    finally:
        for handler in handlers:
            handler.removeFilter(named)


@contextmanager
def replaced_dir(target: str | os.PathLike[str], force: bool = False,
                 carried: Sequence[str] = (), inputs: Sequence[str | os.PathLike[str]] = ()) -> Iterator[Path]:
    """A fresh folder to write into, swapped in for `target` when the block ends without error;
    the old target's `carried` files (names, with any same-named prefix siblings such as
    SQLite's -wal) start out in it. `inputs` are what the run reads (see `check_output_dir`)."""
    path = check_output_dir(target, force, inputs).absolute()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.new-", dir=path.parent))
    except OSError as exc:  # named by the folder asked for, not by the temporary one beside it
        raise creation_error(path, exc) from None
    os.chmod(tmp, umask_mode(0o777))
    moved = [f for name in carried if path.is_dir() for f in path.glob(name + "*") if f.is_file()]
    for f in moved:
        os.rename(f, tmp / f.name)
    try:
        with _naming_target(tmp, path):
            yield tmp
    except BaseException:
        for f in moved:
            if (tmp / f.name).exists() and path.is_dir():
                os.rename(tmp / f.name, f)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    try:
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
            os.rename(path, old / path.name)
        os.rename(tmp, path)
    except OSError as exc:
        if old is not None and (old / path.name).exists() and not path.exists():
            os.rename(old / path.name, path)  # the earlier output back in place
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        raise OutputSwapError(f"the finished output could not replace {path} ({exc.strerror or exc}: a mount point, "
                              f"another file system or an immutable folder cannot be swapped); it is in {tmp}") from None
    fsync_directory(path.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
