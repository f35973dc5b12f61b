"""One process at a time in a run folder: an advisory lock (``fcntl.flock``) on ``<run>/.lock``.

Two processes driving the same life would interleave their trips and checkpoints and lose one
of them; two commands continuing the same experiment would do that to every life. So
:class:`~cogrun.runtime.RuntimeLife` holds its folder's lock for as long as it is open, and
the experiment runner skips a life whose lock another process holds. The lock is the kernel's:
a process that dies, however it dies, lets it go. Within one process it is re-entrant (the
runner takes it before it clears a folder, then the learner it starts takes it again).

Examples:
    >>> import tempfile
    >>> run = tempfile.mkdtemp()
    >>> lock = RunDirLock(run)
    >>> again = RunDirLock(run)  # the same process: re-entrant
    >>> again.release(); lock.release()
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from cogrun.runtime.errors import ConfigError, UserError

__all__ = ["LOCK_FILE", "RunDirBusyError", "RunDirLock"]

LOCK_FILE = ".lock"
_HELD: dict[Path, list[int]] = {}  # lock file -> [descriptor, holders in this process]


class RunDirBusyError(UserError, RuntimeError):
    """The run folder is in use by another process."""

    def __init__(self, run_dir: Path, holder: str) -> None:
        self.run_dir, self.holder = run_dir, holder
        super().__init__(f"{run_dir} is in use by another process ({holder}): one process "
                         f"at a time may drive a life; wait for it or stop it")


class RunDirLock:
    """Holds ``run_dir``'s lock until :meth:`release` (or the process ends); raises
    :class:`RunDirBusyError` at once, naming the holder's pid, when another process has it."""

    def __init__(self, run_dir: str | Path) -> None:
        folder = Path(run_dir)
        if folder.exists() and not folder.is_dir():
            raise ConfigError(f"{folder} is a file: a run folder is a folder (pick another)")
        folder.mkdir(parents=True, exist_ok=True)
        self.path = (folder / LOCK_FILE).resolve()
        self._held = False
        if self.path in _HELD:
            _HELD[self.path][1] += 1
        else:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "pid unknown"
                os.close(fd)
                raise RunDirBusyError(folder, holder) from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"pid {os.getpid()}\n".encode(), 0)
            _HELD[self.path] = [fd, 1]
        self._held = True

    def release(self) -> None:
        """Lets the lock go (once per :class:`RunDirLock`; the last holder unlocks)."""
        if not self._held:
            return
        self._held = False
        entry = _HELD[self.path]
        entry[1] -= 1
        if entry[1] == 0:
            del _HELD[self.path]
            os.ftruncate(entry[0], 0)
            fcntl.flock(entry[0], fcntl.LOCK_UN)
            os.close(entry[0])

    def __enter__(self) -> RunDirLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
