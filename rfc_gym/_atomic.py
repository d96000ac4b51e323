"""Atomic file writes: a crash leaves either the old file or the new one, never half of one.

Every file rfc_gym writes (reference caches, checkpoints, downloads, logs that are finished
in one go) goes through :func:`atomic_path`: the data is written to a temporary file in the
destination's own directory (so the final ``os.replace`` is a same-filesystem rename), flushed
and fsynced, and only then renamed over the destination.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it onto ``path``.

    The caller writes whatever it likes to the yielded path (``np.savez``, ``torch.save``,
    a download). If the block raises, the temporary file is removed and ``path`` is untouched.

    :param path: final destination.
    :param suffix: suffix for the temporary file (some writers, e.g. ``np.savez``, append their
        own extension unless the name already ends with it).
    """
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=suffix + ".tmp", dir=dest.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    # mkstemp creates 0600; give the final file the permissions a plain open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        # fsync the data before the rename so a power cut cannot leave an empty file in place.
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, dest)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode(encoding))
