"""ROS domains taken under a lock, so that two graphs on one machine never share one (docs/robot.md,
"Domains").

A domain is taken by holding an exclusive fcntl lock on `<temp dir>/wmr-ros-domains/<id>.lock` for
as long as the graph runs; the kernel releases it when the process ends, however it ends, so a
crashed run never leaves a domain taken. The test suite (test/conftest.py) and `wmr run`/`compare`/
`demo` take theirs this way. Automatic choices stay within 1-101: domain 0 is every ROS install's
default (a robot's graph may be there), and above 101 a domain's ports can fall into Linux's
ephemeral range (Fast DDS refuses anything above 232 outright). Pure: no rclpy.
"""
from __future__ import annotations

import errno
import fcntl
import os
import tempfile
import time
from pathlib import Path

MAX_DOMAIN_ID = 232          # Fast DDS refuses larger ids
AUTOMATIC_DOMAIN_IDS = range(1, 102)
LOCK_DIR_ENV = 'WMR_DOMAIN_LOCK_DIR'   # where the lock files live (default: <temp dir>/wmr-ros-domains)


class DomainBusyError(RuntimeError):
    """The domain (or every automatic one) is held by another process."""


def lock_dir() -> Path:
    path = Path(os.environ.get(LOCK_DIR_ENV) or Path(tempfile.gettempdir()) / 'wmr-ros-domains')
    path.mkdir(parents=True, exist_ok=True)
    try:
        path.chmod(0o1777)       # shared by every user of the machine, like /tmp itself
    except PermissionError:
        pass                     # made by another user, who set it already
    return path


def check_domain_id(domain_id: int) -> int:
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= MAX_DOMAIN_ID:
        raise ValueError(f'a ROS domain id is an integer 0..{MAX_DOMAIN_ID}, got {domain_id!r}')
    return domain_id


class DomainLock:
    """One domain held by this process until release() (or the process's end)."""

    def __init__(self, domain_id: int, handle) -> None:
        self.domain_id, self._handle = domain_id, handle

    def release(self) -> None:
        if self._handle is not None:
            self._handle.close()           # closing the file drops the lock
            self._handle = None

    def __enter__(self) -> DomainLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _try_lock(domain_id: int) -> DomainLock | None:
    path = lock_dir() / f'{domain_id}.lock'
    handle = open(path, 'a+')  # noqa: SIM115  (held open: the lock lives as long as the file is open)
    try:
        os.chmod(path, 0o666)
    except PermissionError:
        pass
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        handle.close()
        if error.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            return None
        raise
    handle.seek(0)
    handle.truncate()
    handle.write(f'{os.getpid()}\n')
    handle.flush()
    return DomainLock(domain_id, handle)


def environment_domain_id() -> tuple[int, ...]:
    """The environment's ROS_DOMAIN_ID as a tuple for `avoid` (empty when unset or not a number)."""
    text = os.environ.get('ROS_DOMAIN_ID', '').strip()
    return (int(text),) if text.isdigit() else ()


def holder(domain_id: int) -> str:
    """The pid written by the process holding the domain (best effort, for messages)."""
    try:
        return (lock_dir() / f'{domain_id}.lock').read_text().strip() or '?'
    except OSError:
        return '?'


def claim_domain(domain_id: int | None = None, *, wait_s: float = 0.0, poll_s: float = 0.5,
                 avoid: tuple[int, ...] = ()) -> DomainLock:
    """Take `domain_id` (waiting up to wait_s for its holder to finish), or the first free automatic
    one not in `avoid` (e.g. the environment's ROS_DOMAIN_ID: a graph that takes no lock may be there).

    Automatic choices start at an offset from the pid, so that runs started together do not all
    contend for the same first ids.
    """
    if domain_id is not None:
        check_domain_id(domain_id)
        deadline = time.monotonic() + wait_s
        while True:
            lock = _try_lock(domain_id)
            if lock is not None:
                return lock
            if time.monotonic() >= deadline:
                raise DomainBusyError(f'ROS domain {domain_id} is taken by another run (pid {holder(domain_id)})')
            time.sleep(poll_s)
    ids = [i for i in AUTOMATIC_DOMAIN_IDS if i not in avoid]
    start = os.getpid() % len(ids)
    for candidate in ids[start:] + ids[:start]:
        lock = _try_lock(candidate)
        if lock is not None:
            return lock
    raise DomainBusyError(f'every ROS domain {ids[0]}-{ids[-1]} is taken by another run')
