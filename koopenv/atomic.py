"""Atomic file writes: an interrupted save never leaves a half-written artefact.

The bytes go to a temporary file in the destination's folder, are flushed to disk, and the
temporary file then replaces the destination in one ``os.replace`` (atomic on POSIX and
Windows within one file system). On any error the temporary file is removed and the
destination is as it was.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_atomic(path: str | os.PathLike[str], data: bytes | str) -> Path:
    """Write ``data`` to ``path`` atomically.

    :param path: destination file; its folder must exist
    :param data: the content (``str`` is written as UTF-8)
    :return: the path written
    """
    path = Path(path)
    payload = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
