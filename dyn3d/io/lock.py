"""Exclusive output folders: one dyn3d run writes into a folder at a time.

Two ``bench eval`` runs on one ``--out`` used to both exit 0 with every id written twice. Every
command that writes a resumable output folder (``bench eval --out``, ``bench build --out``, the
trainers' ``output_dir``) now holds :func:`exclusive_lock` on it for as long as it writes:

* the lock is :func:`fcntl.flock` on ``FOLDER/.dyn3d.lock`` (or another ``name``, e.g. one per build
  shard so that shards of one build still run side by side), held by an open file descriptor, so
  the kernel drops it the moment the holder dies: a stale lock file left by a killed run (its PID
  no longer running) is simply taken over;
* the holder's PID is written inside, so a refused run names it; a run that finishes removes the
  file again (still holding the lock; a newcomer checks that the file it locked is still the one
  at the path);
* a second run refuses at once (never waits) with :class:`FolderLockedError`, a ``ValueError``
  whose one-line message names the folder and the holder's PID;
* the lock is re-entrant within one process (a library call that locks the folder its caller
  already locked goes on), because flock would otherwise refuse a second descriptor of the same
  process.

* the lock file is never opened through a link: a symbolic link planted at its path (which
  would make the run truncate the file it points to) or a hard link to another file is refused
  with :class:`~dyn3d.io.paths.UnsafePathError`, naming the path, before anything is written.

POSIX only (``fcntl``); where it is missing (Windows) the lock is a no-op.
"""

from __future__ import annotations

import contextlib
import os
import stat
import threading
from collections.abc import Iterator
from pathlib import Path

from dyn3d.io.paths import UnsafePathError, open_no_follow

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = ["LOCK_NAME", "FolderLockedError", "exclusive_lock", "lock_holder"]

LOCK_NAME = ".dyn3d.lock"

# lock file path → [file descriptor, depth] of the locks this process holds (re-entrancy)
_held: dict[str, list[int]] = {}
_guard = threading.Lock()


class FolderLockedError(ValueError):
    """Another live process holds the lock of an output folder."""


def lock_holder(path: str | os.PathLike) -> int | None:
    """The PID written in lock file ``path`` (None when absent or unreadable).

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / LOCK_NAME
        >>> _ = p.write_text("123\\n"); lock_holder(p)
        123
    """
    try:
        with os.fdopen(open_no_follow(path, os.O_RDONLY, source="lock"), "rb") as f:
            text = f.read(64).decode("ascii", errors="replace").strip()
    except (OSError, UnsafePathError):
        return None
    return int(text) if text.isdigit() else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


@contextlib.contextmanager
def exclusive_lock(folder: str | os.PathLike, name: str = LOCK_NAME) -> Iterator[Path]:
    """Hold the exclusive lock of ``folder`` (created) while the ``with`` block runs.

    Raises:
        FolderLockedError: another process holds it; the message names the folder and its PID.

    Example:
        >>> import tempfile
        >>> d = tempfile.mkdtemp()
        >>> with exclusive_lock(d) as p:
        ...     lock_holder(p) == os.getpid()
        True
    """
    folder = Path(folder)
    created = not folder.exists()
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    key = str(path.resolve())
    with _guard:
        if key in _held:
            _held[key][1] += 1
            fd = None
        else:
            fd = _acquire(folder, path)
            _held[key] = [fd, 1]
    try:
        yield path
    finally:
        with _guard:
            entry = _held[key]
            entry[1] -= 1
            if entry[1] == 0:
                del _held[key]
                _release(path, entry[0])
                if created:  # a run refused before it wrote anything leaves no empty folder
                    with contextlib.suppress(OSError):
                        folder.rmdir()


def _acquire(folder: Path, path: Path) -> int:
    while True:
        fd = open_no_follow(path, os.O_RDWR | os.O_CREAT, 0o644, source=f"{folder}: lock")
        _refuse_shared(fd, path)
        if fcntl is None:  # pragma: no cover - Windows: no lock, keep going
            return fd
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            break
        # The holder we waited on removes the file before it unlocks; if we locked that removed
        # file, the lock is worthless: open the path again.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:
            os.close(fd)
            continue
        # We own it now: a PID left inside by a dead holder is stale and is replaced.
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        os.fsync(fd)
        return fd
    pid = lock_holder(path)
    who = f"pid {pid}" if pid is not None else "another process"
    if pid is not None and not _alive(pid):
        # the lock is held by a descriptor that outlived the writer (e.g. inherited by a child)
        who += " (no longer running; a child process of it still holds the lock)"
    raise FolderLockedError(
        f"{folder} is in use by another dyn3d run ({who}, lock file {path}); "
        "wait for it to finish or use another output folder"
    )


def _refuse_shared(fd: int, path: Path) -> None:
    """Close ``fd`` and refuse when it is not a plain file of its own (a hard link to another)."""
    st = os.fstat(fd)
    if stat.S_ISREG(st.st_mode) and st.st_nlink == 1:
        return
    os.close(fd)
    kind = "not a regular file" if not stat.S_ISREG(st.st_mode) else f"has {st.st_nlink} hard links"
    raise UnsafePathError(
        f"{path}: the lock file {kind}; dyn3d never writes a lock into another file: remove it"
    )


def _release(path: Path, fd: int) -> None:
    # remove the file while still holding the lock (a waiter re-checks the inode), so a finished
    # run leaves its folder as it found it
    with contextlib.suppress(OSError):
        path.unlink()
    os.close(fd)  # closing the descriptor drops the flock
