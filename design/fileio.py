"""Writing output files safely: atomically (never a half-written file), and checked writable before
any work is done, so a bad output path costs nothing."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from design.validate import SchemaError


def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write a file via a temp file in the same folder and rename: never a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # as open() would make it, not mkstemp's 0600
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def check_writable(path: str | os.PathLike, option: str) -> None:
    """SchemaError naming ``option`` unless ``path`` can be written (checked before any work is done)."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise SchemaError(f"{option} {path}: is a directory")
    if path.exists() and not path.is_file():
        raise SchemaError(f"{option} {path}: is not a regular file")
    if parent.exists() and not parent.is_dir():
        raise SchemaError(f"{option} {path}: {parent} is not a directory")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise SchemaError(f"{option} {path}: {probe} is not a directory")
    if not os.access(probe, os.W_OK) or str(probe.resolve()).startswith(("/proc", "/sys")):
        raise SchemaError(f"{option} {path}: cannot write there")
