"""One process records in a meal log at a time.

A second ``feedd`` on the same data directory (a demo started while the daemon serves) would take the
first one's open meal for a crashed one and mark it interrupted, and the first one's meal end would
then be refused. So the process that opens a meal log holds a POSIX lock on ``<log>.owner`` (it holds
the pid, for the message) until its last log on that file closes; another process is refused, naming
the pid and the way out. POSIX locks belong to the process: several logs on one file in one process
(a reader beside the daemon's, tests) share it, and a killed process's lock goes with it, so the
next start still recovers its meals.
"""

from __future__ import annotations

import errno
import fcntl
import os
import threading
from pathlib import Path

from feedd.errors import FeeddError

_guard = threading.Lock()
_held: dict[Path, tuple[int, int]] = {}  # lock file -> (descriptor, logs open on it in this process)


class MealLogInUse(FeeddError):
    code = "store_in_use"
    http_status = 409


def owner_file(log_path: Path) -> Path:
    path = Path(log_path).resolve()
    return path.with_name(path.name + ".owner")


def acquire(log_path: Path) -> Path:
    """Hold the log for this process (again, if it does already); MealLogInUse if another does."""
    key = owner_file(log_path)
    with _guard:
        if key in _held:
            fd, count = _held[key]
            _held[key] = (fd, count + 1)
            return key
        fd = os.open(key, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            if err.errno not in (errno.EACCES, errno.EAGAIN):  # no locks here at all (NFS): say that
                os.close(fd)
                raise FeeddError(f"cannot lock {key}: {err}", code="store_failed") from err
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise MealLogInUse(
                f"another feedd process (pid {holder}) is recording meals in {Path(log_path).resolve()}; "
                "stop it, or give this one its own data directory (store.data_dir, e.g. "
                "FEEDD_STORE__DATA_DIR=/tmp/feedd-demo)"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        _held[key] = (fd, 1)
        return key


def release(key: Path) -> None:
    """One log on the file closed; the last one lets the lock go."""
    with _guard:
        held = _held.get(key)
        if held is None:
            return
        fd, count = held
        if count > 1:
            _held[key] = (fd, count - 1)
            return
        del _held[key]
        os.close(fd)  # closing the descriptor drops the process's lock
