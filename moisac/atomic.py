"""Atomic file writes, orphan clean-up, storage errors and named kill points.

`atomic_write` writes a temporary file in the target's folder, flushes and fsyncs it, gives it the
user's umask permissions and renames it over the name: a kill at any moment leaves the old file or
the new one, never half of one. Every result, checkpoint and cache entry of the toolkit is written
through it.

* Temporary files are named ``<name>.<pid>.<8 random chars>.tmp``. A kill between their creation and
  the rename leaves one behind; `clean_orphans` removes those whose writer is gone (training calls it
  on its run directory at start-up; the study runner can call it on a job or run folder it holds).
* Permissions: `tempfile.mkstemp` creates 0600; the file is set to ``0o666 & ~umask`` before the
  rename, as `open` would have made it (the umask is read once, at import).
* Any `OSError` of the write (missing, read-only or full storage, the file-size limit) is raised as one
  `StorageError` naming the target path and the cause (``strerror``), also when it happened inside a
  writer such as ``torch.save``, whose own message buries it.
* `fault_point` is the hook of the fault-injection suite (tests/test_reliability_train.py,
  tests/test_reliability_runner.py).
"""

from __future__ import annotations

import errno
import os
import re
import signal
import tempfile
from pathlib import Path
from typing import Any, BinaryIO, Callable

__all__ = ["atomic_write", "atomic_write_text", "check_writable", "clean_orphans", "fault_point", "StorageError", "KILL_ENV",
           "FILE_MODE"]

KILL_ENV = "MOISAC_KILL_AT"


def _read_umask() -> int:
    old = os.umask(0)
    os.umask(old)
    return old


FILE_MODE = 0o666 & ~_read_umask()  # the mode `open` gives a new file under this process's umask


class StorageError(OSError):
    """A file that cannot be written (or removed): ``path`` is the file meant, ``cause`` the `OSError`
    (its ``strerror`` is in the message). One line, fit for ``moisac: error: ...``."""

    def __init__(self, path: str | Path, cause: BaseException, action: str = "write"):
        errno_ = getattr(cause, "errno", None)
        strerror = getattr(cause, "strerror", None) or str(cause) or type(cause).__name__
        super().__init__(errno_, strerror, str(path))
        self.path, self.cause, self.action = Path(path), cause, action

    def __str__(self) -> str:
        return f"{self.path}: cannot {self.action} ({self.strerror})"

    def __reduce__(self):  # picklable across process pools
        return (StorageError, (str(self.path), OSError(self.errno, self.strerror), self.action))


# -- kill points ------------------------------------------------------------------------------------
_hits: dict[str, int] = {}


def fault_point(name: str) -> None:
    """A named point where the fault-injection suite kills the process.

    Off (the normal case) it costs one environment lookup. With ``MOISAC_KILL_AT=<name>`` the process
    sends itself SIGKILL at the first pass through the point called `name`; with
    ``MOISAC_KILL_AT=<name>:<N>`` at its N-th pass (counted per process). Names are dotted,
    ``<component>.<when>[.<what>]``; the points so far:

    ======================================  ==========================================================
    ``atomic.before_replace``               atomic_write: temporary file written and fsynced, not
                                            renamed (leaves an orphan ``*.tmp``)
    ``atomic.after_replace``                atomic_write: renamed over the target
    ``train.before_csv.episodes``           a save of training (`solvers.drl.checkpoint.RunDir.save`),
    ``train.after_csv.episodes``            in this order: around episodes.csv,
    ``train.before_csv.eval``               around eval.csv
    ``train.after_csv.eval``
    ``train.before_checkpoint``             and around checkpoint.pt (the commit point, written last)
    ``train.after_checkpoint``
    ``runner.before_result``                a run's write in the study cache (`moisac.runner.cache.
    ``runner.after_result``                 Cache.write_run`): config.json written; around result.json,
    ``runner.before_done``                  then around the ``done`` marker (the commit point)
    ``runner.after_done``
    ======================================  ==========================================================

    The ``atomic.*`` points pass at every atomic write of the process (count them with ``:N``), the
    ``runner.*`` points at every run the runner writes. Counts are per process: in a pool each worker
    counts its own passes. A new point is one call,
    ``fault_point("runner.before_result")`` say; list it here and add it to the suite's table.
    """
    want = os.environ.get(KILL_ENV)
    if not want:
        return
    target, _, nth = want.partition(":")
    if target != name:
        return
    _hits[name] = n = _hits.get(name, 0) + 1
    if n == (int(nth) if nth else 1):
        os.kill(os.getpid(), getattr(signal, "SIGKILL", signal.SIGTERM))


# -- atomic writes ------------------------------------------------------------------------------------
class _Recording:
    """A binary file object that remembers the first OSError its writes raised (torch.save turns it
    into a RuntimeError of its own)."""

    def __init__(self, f: BinaryIO):
        self._f, self.error = f, None

    def write(self, b) -> int:
        try:
            return self._f.write(b)
        except OSError as e:
            self.error = self.error or e
            raise

    def flush(self) -> None:
        try:
            self._f.flush()
        except OSError as e:
            self.error = self.error or e
            raise

    def __getattr__(self, name: str) -> Any:
        return getattr(self._f, name)


def atomic_write(path: str | Path, data: bytes | Callable[[BinaryIO], object]) -> None:
    """Write `data` (bytes, or a function that writes to a binary file object) to `path` atomically.

    Raises `StorageError` (path and cause) where the storage fails; any other error of `data` as it is.
    Nothing is left behind either way."""
    path = Path(path)
    tmp: str | None = None
    rec: _Recording | None = None
    try:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except (FileExistsError, NotADirectoryError) as e:  # mkdir says "File exists" for a file above
            raise StorageError(path, _not_a_directory(path.parent) or e) from None
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{path.name}.{os.getpid()}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            rec = _Recording(f)
            if callable(data):
                data(rec)
            else:
                rec.write(data)
            rec.flush()
            os.fsync(f.fileno())
            if hasattr(os, "fchmod"):
                os.fchmod(f.fileno(), FILE_MODE)
            else:  # pragma: no cover - not POSIX
                os.chmod(tmp, FILE_MODE)
        fault_point("atomic.before_replace")
        os.replace(tmp, path)
        tmp = None
        fault_point("atomic.after_replace")
    except BaseException as e:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        if isinstance(e, StorageError):
            raise
        if isinstance(e, OSError):
            raise StorageError(path, e) from None
        if rec is not None and rec.error is not None:  # a writer (torch.save) wrapped the real cause
            raise StorageError(path, rec.error) from None
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write(path, text.encode())


def check_writable(path: str | Path) -> None:
    """StorageError now, before any work, when `path` cannot be written because a regular file stands
    where one of its folders must be (the check `atomic_write` would fail at, made up front)."""
    err = _not_a_directory(Path(path).parent)
    if err is not None:
        raise StorageError(Path(path), err)


def _not_a_directory(folder: str | Path) -> NotADirectoryError | None:
    """Why `folder` cannot be made: the nearest existing path at or above it when that is not a
    directory (a regular file), as a NotADirectoryError naming it; None when it is a directory."""
    for p in (Path(folder), *Path(folder).parents):
        if p.exists() or p.is_symlink():
            if p.is_dir():
                return None
            return NotADirectoryError(errno.ENOTDIR, f"{p} is not a directory", str(p))
    return None


# -- orphans ------------------------------------------------------------------------------------------
_TMP = re.compile(r"^(?P<name>.+?)(?:\.(?P<pid>\d+))?\.[A-Za-z0-9_]{8}\.tmp$")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # it exists, under another user
        return True
    return True


def clean_orphans(folder: str | Path, recursive: bool = False) -> list[Path]:
    """Remove the temporary files that killed `atomic_write` calls left in `folder` (and below it with
    ``recursive``); returns the paths removed. A file whose writer process is still running on this
    machine is kept (two processes writing one folder). (Across machines on a shared file system the pid
    says nothing: hold the folder's lock, as the study runner does, before calling this.)"""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for p in folder.rglob("*.tmp") if recursive else folder.glob("*.tmp"):
        m = _TMP.match(p.name)
        if not m or not p.is_file() or (m["pid"] is not None and _alive(int(m["pid"]))):
            continue
        try:
            p.unlink()
        except FileNotFoundError:
            continue
        except OSError as e:
            raise StorageError(p, e, "remove") from None
        removed.append(p)
    return removed
