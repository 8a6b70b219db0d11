"""Crash-safe file writes for checkpoints, manifests and datasets.

A long run that dies mid-write must never leave a half-written checkpoint or
dataset that a resume would then trust. Each helper writes beside the target and
renames into place in one step, and removes its temporary on an error:

* :func:`atomic_write_bytes` -- bytes to a file (flushed to disk first);
* :func:`atomic_file` -- a temporary file path to write by any means (e.g. a zip);
* :func:`atomic_dir` -- a temporary folder to fill, which then replaces the target folder.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def atomic_file(path: str | Path, tmp_name: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without an error it is
    renamed to ``path`` (``os.replace``), and it never outlives the block."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(tmp_name or f".{path.name}.tmp{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file + fsync + ``os.replace``)."""
    path = Path(path)
    with atomic_file(path) as tmp, open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    return path


def atomic_write_json(path: str | Path, data: object) -> Path:
    """Write ``data`` as indented JSON to ``path`` atomically (:func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, (json.dumps(data, indent=2) + "\n").encode())


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a fresh temporary folder beside ``path`` to fill; when the block ends without
    an error it replaces ``path`` (an existing folder there is removed first) and is
    made readable by all (0755, as a shared dataset should be). On an error it is
    removed and ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o755)  # mkdtemp makes it 0700
        if path.exists():
            shutil.rmtree(path)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
