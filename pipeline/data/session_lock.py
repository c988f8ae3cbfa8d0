"""One writer per session: an OS-level lock on a file inside the session folder.

Every writer of a session (``process``, ``detect``, ``import-keypoints``, the application's open
document) holds :func:`session_lock` while it writes. The lock is ``flock`` on
``SESSION/.furelise.lock``: the operating system releases it when the holder's process ends, even
by ``kill -9``, so a crashed writer never leaves the session locked. The file itself stays (an
empty lock file is harmless); while a lock is held it names its holder (command, process id,
host, since when), so the second writer can say who it waits for.

A second writer either waits (``wait_s``) or is refused with one line naming the holder
(:class:`SessionLocked`, an :class:`~pipeline.core.errors.InputError`).

Locks are advisory: a program that does not ask is not stopped. Network file systems that do not
support ``flock`` (some NFS mounts) make every lock succeed; the lock is then a no-op.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

from pipeline.core.errors import InputError

__all__ = ["LOCK_FILE", "SessionLock", "SessionLocked", "lock_holder", "session_lock"]

#: The lock file's name inside a session folder.
LOCK_FILE = ".furelise.lock"
#: How often (s) a waiting writer tries again.
_RETRY_S = 0.1

try:
    import fcntl
except ImportError:  # not on Windows: there, msvcrt's region locks stand in
    fcntl = None  # type: ignore[assignment]
    import msvcrt


class SessionLocked(InputError):
    """Another writer holds the session."""

    def __init__(self, root: Path, holder: str) -> None:
        self.holder = holder
        super().__init__(
            root,
            f"is being written by {holder}: wait for it to finish (or close it in the app), "
            f"then try again",
        )


class SessionLock:
    """The session's write lock, held from :meth:`acquire` to :meth:`release` (for a writer whose
    hold does not fit a ``with`` block: the application's open document).

    Parameters
    ----------
    root
        The session folder (it must exist).
    holder
        Who asks, as another writer would be told (``"main.py process"``, ``"the app"``).
    """

    def __init__(self, root: str | os.PathLike[str], holder: str) -> None:
        self.root = Path(root)
        self.holder = holder
        self._handle = None

    @property
    def held(self) -> bool:
        return self._handle is not None

    def acquire(self, wait_s: float = 0.0) -> None:
        """Take the lock, waiting up to ``wait_s`` seconds for another writer.

        Raises
        ------
        SessionLocked
            Another process holds it (after ``wait_s``).
        InputError
            The session folder is missing, or the lock file cannot be created (read-only).
        """
        if self._handle is not None:
            return
        if not self.root.is_dir():
            raise InputError(self.root, "no such session file")  # as the session readers say
        path = self.root / LOCK_FILE
        try:
            handle = open(path, "a+", encoding="utf-8")  # noqa: SIM115 - held until release
        except OSError as error:
            raise InputError(path, f"cannot be written ({error.strerror or error})") from None
        try:
            _acquire(handle, self.root, wait_s)
        except BaseException:
            handle.close()
            raise
        _write_holder(handle, self.holder)
        self._handle = handle

    def release(self) -> None:
        handle, self._handle = self._handle, None
        if handle is None:
            return
        _write_holder(handle, None)
        _release(handle)
        handle.close()


@contextlib.contextmanager
def session_lock(
    root: str | os.PathLike[str], holder: str, *, wait_s: float = 0.0
) -> Iterator[None]:
    """Hold the session's write lock for the ``with`` block (see :class:`SessionLock`).

    Raises
    ------
    SessionLocked
        Another process holds the lock (after ``wait_s``).
    InputError
        The session folder is missing, or the lock file cannot be created.
    """
    lock = SessionLock(root, holder)
    lock.acquire(wait_s)
    try:
        yield
    finally:
        lock.release()


def lock_holder(root: str | os.PathLike[str]) -> str | None:
    """Who holds the session's lock now, or ``None`` when nobody does."""
    path = Path(root) / LOCK_FILE
    if not path.is_file():
        return None
    try:
        with open(path, "a+", encoding="utf-8") as handle:
            if _try_lock(handle):
                _release(handle)
                return None
            return _read_holder(handle)
    except OSError:
        return None


def _acquire(handle, root: Path, wait_s: float) -> None:
    deadline = time.monotonic() + wait_s
    while not _try_lock(handle):
        if time.monotonic() >= deadline:
            raise SessionLocked(root, _read_holder(handle))
        time.sleep(_RETRY_S)


def _try_lock(handle) -> bool:
    try:
        if fcntl is not None:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        else:  # pragma: no cover - Windows
            handle.seek(0)
            msvcrt.locking(handle.fileno(), msvcrt.LK_NBLCK, 1)
        return True
    except OSError as error:
        # Held by another (EAGAIN, EACCES; always so on Windows); any other error is a file
        # system without locks: go on unlocked.
        return fcntl is not None and error.errno not in (errno.EAGAIN, errno.EACCES)


def _release(handle) -> None:
    with contextlib.suppress(OSError):
        if fcntl is not None:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)
        else:  # pragma: no cover - Windows
            handle.seek(0)
            msvcrt.locking(handle.fileno(), msvcrt.LK_UNLCK, 1)


def _write_holder(handle, holder: str | None) -> None:
    """Name the holder in the file (cleared on release); a failure to write it is harmless."""
    with contextlib.suppress(OSError):
        handle.seek(0)
        handle.truncate()
        if holder is not None:
            record = {
                "holder": holder,
                "pid": os.getpid(),
                "host": socket.gethostname(),
                "since": time.strftime("%Y-%m-%d %H:%M:%S"),
            }
            handle.write(json.dumps(record))
        handle.flush()


def _read_holder(handle) -> str:
    with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
        handle.seek(0)
        record = json.loads(handle.read(4096) or "{}")
        return (
            f"{record['holder']} (process {int(record['pid'])} on {record['host']}, "
            f"since {record['since']})"
        )
    return "another program"
