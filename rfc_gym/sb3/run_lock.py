"""One writer per run folder: an exclusive ``fcntl.flock`` on ``RUN_DIR/run.lock``.

``rfc-gym train`` (:func:`rfc_gym.sb3.train.train`) holds the lock for the whole run, so a second
training into the same ``--out`` is refused at once, with a message naming the process that holds
it (pid, host, start time and command, which the holder writes into the lock file), instead of
both running and overwriting each other's checkpoints.

A lock held by a process that died (SIGKILL, a crash, a reboot) is *stale* and is recovered
without any action: the kernel releases a ``flock`` when the holder's file descriptor closes,
however the process ended, so the next run simply takes it and rewrites the holder's details.
The lock file of a run is never deleted (deleting it while another process is opening it would
let two processes lock two different files); after a clean exit it is left empty. The one
exception is a folder the lock itself created and in which nothing else was written (a start
refused after taking the lock): it is removed with its lock file while still held, so a refused
start leaves no empty run folder behind, and a process that opened the old lock file meanwhile
finds its folder gone instead of writing into it.

``flock`` is per open file, so two runs in one process also exclude each other. It works on
local file systems; on NFS it depends on the server (Linux ≥ 2.6.12 emulates it with byte-range
locks, which NFS supports).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path

__all__ = ["LOCK_NAME", "RunLockedError", "run_lock", "lock_holder"]

LOCK_NAME = "run.lock"


class RunLockedError(RuntimeError):
    """Another process is writing this run folder."""


def lock_holder(run_dir: str | os.PathLike) -> dict | None:
    """The holder details written into ``run_dir``'s lock file (pid, host, started, argv), or None
    when the file is absent, empty or unreadable. Says nothing about whether it is still held."""
    try:
        text = (Path(run_dir) / LOCK_NAME).read_text()
        holder = json.loads(text) if text.strip() else None
    except (OSError, ValueError):
        return None
    return holder if isinstance(holder, dict) else None


def _describe(holder: dict | None) -> str:
    if not holder:
        return "another process (it has not written its details yet)"
    cmd = " ".join(str(a) for a in holder.get("argv", []))
    return (
        f"process {holder.get('pid')} on host {holder.get('host')} (started {holder.get('started')}"
        + (f": {cmd}" if cmd else "")
        + ")"
    )


def _remove_if_unused(run_dir: Path, lock_path: Path) -> None:
    """Remove ``run_dir`` and its lock file if nothing else was written into it (call while holding
    the lock)."""
    with contextlib.suppress(OSError):
        if [p.name for p in run_dir.iterdir()] == [lock_path.name]:
            lock_path.unlink()
            run_dir.rmdir()


@contextlib.contextmanager
def run_lock(run_dir: str | os.PathLike) -> Iterator[Path]:
    """Hold the exclusive lock of ``run_dir`` (created if missing) for the ``with`` block.

    :raises RunLockedError: another process holds it; the message names that process and the fix.
    :raises NotADirectoryError: ``run_dir`` (or a parent) is a file.
    """
    run_dir = Path(run_dir)
    created = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunLockedError(
                f"{run_dir} is being written by {_describe(lock_holder(run_dir))}; lock file {path}. "
                "Two trainings into one folder would overwrite each other's checkpoints: wait for that run "
                "to finish (or stop it), or train into another --out."
            ) from None
        holder = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "argv": list(sys.argv),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(holder) + "\n").encode(), 0)
        try:
            yield path
        finally:
            os.ftruncate(fd, 0)  # still held here: nobody else can be reading a half-written holder
            if created:
                _remove_if_unused(run_dir, path)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)
