"""One session per rig: an exclusive lock on each CAN channel and serial port a session opens.

A second session on the same rig would bring the drives up again under the
first one's loop (knocking its drives out of "operation enabled") and read
half of its gyro bytes. So before anything is opened, each device the rig
file names is locked: an ``flock`` on a lock file (which also says who holds
it: pid, command, since when) and, where the channel is a device file (a
serial port, an SLCAN adapter's tty, a pseudo-terminal), an ``flock`` on the
device itself, which holds across users whatever lock directory each uses.
Both go with the process: a killed session leaves nothing to clean up.

The built-in emulator has nothing to share (its bus and serial line are the
session's own), so it takes no lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from rig.config.rigfile import RigConfig
from rig.errors import RigInUseError

__all__ = ["LOCK_DIRECTORIES", "RigLock", "check_rig_free", "lock_rig", "rig_resources"]

#: Where lock files go: the first of these that can be written (FHS: /run/lock).
LOCK_DIRECTORIES = (Path("/run/lock/gimbal-rig"), Path("/var/lock/gimbal-rig"), Path("/tmp/gimbal-rig-locks"))


@dataclass(frozen=True)
class Resource:
    """A device a session opens: what it is (for the message) and its key (for the lock)."""

    what: str
    key: str
    device: Path | None  # a device file to flock as well


def _device(name: str) -> Path | None:
    if "://" in name:  # a pyserial URL: no device file
        return None
    path = Path(name)
    return path.resolve() if path.exists() and not path.is_dir() else None


def rig_resources(cfg: RigConfig) -> list[Resource]:
    """The CAN channel and the gyro port of the rig file (none with the built-in emulator)."""
    if cfg.gyro.port == "":
        return []
    c = cfg.can
    can_dev = _device(c.channel) if c.interface in ("slcan", "serial", "robotell", "seeedstudio") else None
    gyro_dev = _device(cfg.gyro.port)
    return [
        Resource(f"CAN channel {c.interface}:{c.channel}", f"can-{c.interface}-{can_dev or c.channel}", can_dev),
        Resource(f"gyro port {cfg.gyro.port}", f"serial-{gyro_dev or cfg.gyro.port}", gyro_dev),
    ]


def _lock_directory() -> Path:
    for d in LOCK_DIRECTORIES:
        with contextlib.suppress(OSError):
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK | os.X_OK):
                return d
    raise RigInUseError(
        f"no lock directory can be written ({', '.join(str(d) for d in LOCK_DIRECTORIES)}): "
        "the rig cannot be locked for this session"
    )


def _command() -> str:
    argv = sys.argv or ["?"]
    name = Path(argv[0]).name
    if name in ("main.py", "__main__.py", "-m", "-c"):
        name = "gimbal-rig"
    return " ".join([name, *argv[1:]])


@dataclass
class RigLock:
    """The locks a session holds (release with :meth:`release`, or as a context manager)."""

    fds: list[int] = field(default_factory=list)

    def release(self) -> None:
        """Give every lock back (closing a descriptor releases its flock)."""
        fds, self.fds = self.fds, []
        for fd in reversed(fds):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> RigLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _holder(path: Path) -> str:
    try:
        text = path.read_text(errors="replace").strip()
    except OSError:
        return "another process"
    m = re.match(r"^(\d+) (\d+(?:\.\d*)?) (.*)$", text)
    if m is None:
        return "another process"
    since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(float(m[2])))
    return f"pid {m[1]} ({m[3]}) since {since}"


def lock_rig(cfg: RigConfig) -> RigLock:
    """Lock every device of the rig for this process.

    Raises
    ------
    RigInUseError
        A device is held by another session (the message names it and the
        holder: pid, command, since when), or no lock directory is writable.
    """
    lock = RigLock()
    resources = rig_resources(cfg)
    if not resources:
        return lock
    directory = _lock_directory()
    try:
        for r in resources:
            name = re.sub(r"[^A-Za-z0-9._-]+", "_", r.key).strip("_") + ".lock"
            path = directory / name
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
            lock.fds.append(fd)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RigInUseError(
                    f"the rig is in use: the {r.what} is held by {_holder(path)} (lock {path}); nothing was opened or enabled"
                ) from None
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()} {time.time():.0f} {_command()}\n".encode(errors="replace"))
            if r.device is not None:
                try:
                    dev = os.open(r.device, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK | os.O_CLOEXEC)
                except OSError:
                    continue  # the driver's open says what is wrong with it
                lock.fds.append(dev)
                try:
                    fcntl.flock(dev, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise RigInUseError(
                        f"the rig is in use: the {r.what} ({r.device}) is locked by another process; "
                        "nothing was opened or enabled"
                    ) from None
    except BaseException:
        lock.release()
        raise
    return lock


def check_rig_free(cfg: RigConfig) -> None:
    """Refuse early (before a design or a run directory) if another session holds the rig.

    Raises
    ------
    RigInUseError
        As :func:`lock_rig`; the session's own lock is taken when the rig is opened.
    """
    lock_rig(cfg).release()
