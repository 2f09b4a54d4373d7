"""Every file voxfab writes or reads goes through here.

Outputs: ``check_output_path`` is the one check of an output path (run before any work, so a bad path
costs nothing); ``write_atomic`` (temp file + rename: never a half-written file) and ``open_append``
(journals, logs) refuse the same special files again at the moment they write. A symlink, FIFO,
device or socket at an output path is never replaced or written through (as root, ``-o /dev/null``
would otherwise replace /dev/null with a regular file).

Inputs: ``read_input`` reads a regular file of at most a given size (design/limits.py), refusing a
FIFO or device (``/dev/zero`` never ends, a FIFO blocks forever) and an oversize file before reading;
``read_yaml`` on top of it parses a YAML input strictly (a key given twice is an error).
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path
from typing import Any, TextIO

import yaml

from design.limits import size_text
from design.validate import DuplicateKeyError, SchemaError, StrictLoader


class OutputPathError(SchemaError):
    """An output path voxfab will not write (a special file, a directory, an unwritable folder)."""


def _kind(mode: int) -> str:
    """What a non-regular file is, for a message."""
    for test, name in (
        (stat.S_ISLNK, "a symlink"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISDIR, "a directory"),
    ):
        if test(mode):
            return name
    return "a special file"


def special_file_problem(path: str | os.PathLike) -> str | None:
    """Why the thing at ``path`` must not be written over (not followed if a symlink), or None when
    nothing is there or it is a regular file."""
    try:
        st = os.lstat(path)
    except (FileNotFoundError, NotADirectoryError):  # nothing there (a folder on the way is a file:
        return None  # check_output_path says so)
    except OSError as exc:
        return f"cannot check it ({exc.strerror or exc})"
    if stat.S_ISREG(st.st_mode):
        return None
    if stat.S_ISDIR(st.st_mode):
        return "is a directory"
    return f"is {_kind(st.st_mode)}, not a regular file; voxfab does not write over it"


def check_output_path(path: str | os.PathLike, option: str) -> None:
    """OutputPathError naming ``option`` unless ``path`` can be written as a regular file: nothing or
    a regular file there (no symlink, FIFO, device, socket, directory), its folder writable. The one
    check of every output path of every command, made before any work is done."""
    path = Path(path)
    problem = special_file_problem(path)
    if problem is not None:
        raise OutputPathError(f"{option} {path}: {problem}")
    parent = path.parent if str(path.parent) else Path(".")
    if parent.exists() and not parent.is_dir():
        raise OutputPathError(f"{option} {path}: {parent} is not a folder")
    probe = parent
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise OutputPathError(f"{option} {path}: {probe} is not a folder")
    if not os.access(probe, os.W_OK) or str(probe.resolve()).startswith(("/proc", "/sys")):
        raise OutputPathError(f"{option} {path}: cannot write there")


check_writable = check_output_path  # the name the callers used before it was the one check


def _refuse_special(path: Path) -> None:
    """OutputPathError for a special file at ``path``; a directory is left to the OS call, which
    refuses to replace or open it (an OSError, as the writers' callers expect)."""
    problem = special_file_problem(path)
    if problem is not None and problem != "is a directory":
        raise OutputPathError(f"{path}: {problem}")


def write_atomic(path: str | os.PathLike, data: str | bytes) -> None:
    """Write a file via a temp file in the same folder and rename: never a half-written file, and
    never over a special file (OutputPathError, checked again just before the rename)."""
    path = Path(path)
    _refuse_special(path)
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
        _refuse_special(path)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def open_append(path: str | os.PathLike) -> TextIO:
    """A regular file opened to append (made if missing), never through a symlink and never a FIFO or
    device (OutputPathError): the journals and logs a print keeps open."""
    path = Path(path)
    _refuse_special(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        fd = os.open(path, flags, 0o666)
    except OSError:  # ELOOP: a symlink appeared since; ENXIO: a FIFO with no reader
        _refuse_special(path)
        raise
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise OutputPathError(
            f"{path}: is {_kind(st.st_mode)}, not a regular file; voxfab does not write to it"
        )
    os.set_blocking(fd, True)
    return os.fdopen(fd, "a", encoding="utf-8")


def read_input(
    path: str | os.PathLike, what: str, max_bytes: int, error: type[Exception] = SchemaError
) -> bytes:
    """The bytes of the regular file ``path``, at most ``max_bytes`` (design/limits.py). ``error``
    (naming the file and ``what`` it should be) for a directory, FIFO, device or an oversize file,
    before anything is read; FileNotFoundError and other OSErrors are the caller's to word."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)  # a FIFO opens at once, unread
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path}: not a regular file ({_kind(st.st_mode)}), not {what}")
        too_big = error(
            f"{path}: {size_text(st.st_size)}; {what} may be at most {size_text(max_bytes)} (docs/limits.md)"
        )
        if st.st_size > max_bytes:
            raise too_big
        os.set_blocking(fd, True)
        chunks, total = [], 0
        while total <= max_bytes:  # the size can lie (a growing file): never read past the limit
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
        if total > max_bytes:
            raise too_big
        return b"".join(chunks)
    finally:
        os.close(fd)


def read_input_text(
    path: str | os.PathLike, what: str, max_bytes: int, error: type[Exception] = SchemaError
) -> str:
    """``read_input`` decoded as UTF-8 (UnicodeDecodeError is the caller's to word)."""
    return read_input(path, what, max_bytes, error).decode("utf-8")


def read_yaml(
    path: str | os.PathLike, what: str, max_bytes: int, error: type[Exception] = SchemaError
) -> tuple[Any, str]:
    """(data, text) of the YAML file ``path`` read by ``read_input`` and parsed by StrictLoader; every
    failure is one ``error`` naming the file: no such file, unreadable, a key twice, not valid YAML
    (with its line)."""
    try:
        text = read_input_text(path, what, max_bytes, error)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read: {exc}") from None
    try:
        return yaml.load(text, Loader=StrictLoader), text
    except DuplicateKeyError as exc:
        raise error(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        line = getattr(getattr(exc, "problem_mark", None), "line", None)
        at = f" (line {line + 1})" if line is not None else ""
        raise error(f"{path}: not valid YAML{at}") from None
