"""One writer per run folder: an flock'ed lock file that names its holder.

The writer holds an exclusive `fcntl.flock` on `<folder>/run.lock` for the run's lifetime and
writes its owner record (PID, host name, start time) into it. The kernel drops an flock when its
process dies, however it dies (kill -9 included), so a lock left by a dead run never blocks the
next one, and "is the lock held?" tells a live run from a dead one without trusting a PID that
may have been reused. The PID check is the fallback where a file system refuses flock.
The lock file itself stays in place: deleting it would let a waiting writer lock a file that is
no longer the one the next writer opens.
"""
from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import time
from pathlib import Path

LOCK_NAME = "run.lock"


def owner_record() -> dict:
    """This process as a run owner: PID, host name and start time."""
    return {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S")}


def pid_alive(pid: int) -> bool:
    """Whether a process with this PID exists on this host (signal 0 probes without signalling)."""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, under another user
        return True
    except (OverflowError, ValueError, OSError):
        return False
    return True


class LockHeld(RuntimeError):
    """Another live process holds the lock; `holder` is its owner record (or {} if unreadable)."""

    def __init__(self, holder: dict):
        super().__init__(f"held by PID {holder.get('pid', '?')}")
        self.holder = holder


class RunLock:
    """The lock file of one run folder."""

    def __init__(self, folder: str | Path):
        self.path = Path(folder) / LOCK_NAME
        self._file = None
        self.owner: dict | None = None

    @property
    def held(self) -> bool:
        return self._file is not None

    def holder(self) -> dict:
        """The owner record in the lock file ({} when there is none or it is unreadable)."""
        try:
            rec = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}
        return rec if isinstance(rec, dict) else {}

    def acquire(self) -> dict:
        """Take the lock or raise LockHeld; returns this process's owner record."""
        if self._file is not None:
            return self.owner
        f = open(self.path, "a+")  # not "w": the holder's record must survive a refused attempt
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise LockHeld(self.holder()) from None
        except OSError as err:
            if err.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
                f.close()
                raise
            # no flock on this file system: trust a holder PID that is alive on this host
            holder = self.holder()
            if holder.get("host") == socket.gethostname() and holder.get("pid") != os.getpid() \
                    and pid_alive(holder.get("pid", -1)):
                f.close()
                raise LockHeld(holder) from None
        self.owner = owner_record()
        f.seek(0)
        f.truncate()
        f.write(json.dumps(self.owner) + "\n")
        f.flush()
        os.fsync(f.fileno())
        self._file = f
        return self.owner

    def release(self) -> None:
        """Drop the lock (the file stays; its record is the last owner's)."""
        if self._file is None:
            return
        with contextlib.suppress(OSError):
            fcntl.flock(self._file.fileno(), fcntl.LOCK_UN)
        self._file.close()
        self._file = None

    def held_elsewhere(self) -> bool:
        """Whether another open of the lock file holds it now (a live writer), without taking it."""
        if not self.path.is_file():
            return False
        try:
            with open(self.path) as f:
                try:
                    fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
                except BlockingIOError:
                    return True
                except OSError:  # no flock here: fall back to the holder's PID
                    h = self.holder()
                    return h.get("host") == socket.gethostname() and pid_alive(h.get("pid", -1))
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)
                return False
        except OSError:
            return False
