"""Atomic file writes: a reader sees the old file or the new one, never half of either.

Every writer in the project goes through :func:`atomic_path`: it hands out a temporary path in the
target's folder (so the final rename stays on one file system), and renames it over the target
only when the block finishes without an exception.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from pipeline.core.errors import InputError


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path to write; move it over ``target`` on success.

    Parameters
    ----------
    target
        The file to create or replace. Its folder must exist.
    suffix
        Suffix of the temporary file (some writers, such as ``numpy.savez``, add their own
        extension unless the name already ends with it). Defaults to the target's suffix.

    On an exception the temporary file is removed and ``target`` is left as it was. A folder
    that cannot be written is an :class:`~pipeline.core.errors.InputError` naming the target. The
    temporary files that killed writes of the same target left behind (their process is gone)
    are removed first.
    """
    target = Path(target)
    suffix = target.suffix if suffix is None else suffix
    prefix = f".{target.name}.{TEMPORARY_MARK}"
    _remove_orphans(target.parent, prefix, suffix)
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f"{prefix}{os.getpid()}.", suffix=suffix, dir=target.parent
        )
    except OSError as error:
        raise InputError(target, f"cannot write: {error.strerror or error}") from None
    os.close(fd)
    tmp = Path(tmp_name)
    # mkstemp makes the file private (0600); give it the mode a plain open() would have.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, target)
    except BaseException as error:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        if isinstance(error, PermissionError | IsADirectoryError | NotADirectoryError):
            raise InputError(target, f"cannot write: {error.strerror or error}") from None
        raise


#: Temporary files are named ``.<target>.tmp-<pid>.<random><suffix>``: the writer's process id
#: tells a later writer whether the file is another's write in progress or a killed one's orphan.
TEMPORARY_MARK = "tmp-"


def _remove_orphans(folder: Path, prefix: str, suffix: str) -> None:
    """Remove the temporary files of earlier writes of the same target whose process is gone."""
    try:
        candidates = [p for p in folder.iterdir() if p.name.startswith(prefix)]
    except OSError:
        return
    for path in candidates:
        pid = path.name[len(prefix) :].split(".", 1)[0]
        if pid.isdigit() and path.name.endswith(suffix) and not process_alive(int(pid)):
            with contextlib.suppress(OSError):
                path.unlink()


def process_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (``True`` when that cannot be told: its files stay)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process, or we cannot tell: leave its file alone
    return True


def atomic_write_bytes(target: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``target`` atomically."""
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(target: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` (UTF-8) to ``target`` atomically."""
    atomic_write_bytes(target, text.encode("utf-8"))


def _fsync_file(path: Path) -> None:
    # Flush to disk before the rename, or a crash could leave an empty file under the new name.
    with open(path, "rb") as handle:
        os.fsync(handle.fileno())


def replace_folder(finished: str | os.PathLike[str], target: str | os.PathLike[str]) -> None:
    """Put the ``finished`` folder at ``target``; a folder there before is removed after.

    ``finished`` must sit on ``target``'s file system (beside it). Where the system can
    exchange two names in one step (Linux's ``renameat2``), ``target`` is never missing;
    elsewhere it is missing between two renames, for microseconds.
    """
    finished, target = Path(finished), Path(target)
    if not target.exists():
        os.replace(finished, target)
        return
    if not _exchange(finished, target):
        old = target.with_name(f".{target.name}.old-{os.getpid()}")
        os.replace(target, old)
        os.replace(finished, target)
        finished = old
    shutil.rmtree(finished, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (``renameat2(RENAME_EXCHANGE)``); ``False`` where unsupported."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    result = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    return result == 0
