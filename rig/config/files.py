"""The files a user keeps: read defensively, written whole or not at all."""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

from rig.errors import ConfigError, RecordError

__all__ = ["MAX_FILE_BYTES", "check_writable", "make_directory", "parse_json", "read_text_file", "write_json"]

#: No rig file, plant file or artifact is this large: a bigger one is a mistake
#: (a log or an image given as a rig file), refused before it is read.
MAX_FILE_BYTES = 16 << 20

_KIND = {
    stat.S_IFIFO: "a FIFO",
    stat.S_IFCHR: "a character device",
    stat.S_IFBLK: "a block device",
    stat.S_IFSOCK: "a socket",
    stat.S_IFDIR: "a directory",
}


def read_text_file(path: Path, where: str) -> str:
    """A user file's text: a regular file of UTF-8 text, at most :data:`MAX_FILE_BYTES`.

    Never blocks (a FIFO given as a rig file is refused, not read).

    Raises
    ------
    ConfigError
        ``where``: cannot be read (the OS's reason), is not a regular file,
        is too large, or is not UTF-8 (naming the first bad byte).
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ConfigError(f"{where}: cannot be read ({exc.strerror})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = _KIND.get(stat.S_IFMT(st.st_mode), "not a regular file")
            if kind == "a directory":
                raise ConfigError(f"{where}: cannot be read (Is a directory)")
            raise ConfigError(f"{where}: is {kind}, not a regular file")
        if st.st_size > MAX_FILE_BYTES:
            raise ConfigError(f"{where}: is {st.st_size} bytes; such a file is at most {MAX_FILE_BYTES >> 20} MiB")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{where}: cannot be read ({exc.strerror})") from None
    finally:
        os.close(fd)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{where}: is not UTF-8 text (byte 0x{data[exc.start]:02X} at offset {exc.start})"
        ) from None


def parse_json(text: str, where: str) -> Any:
    """JSON text as Python objects.

    Raises
    ------
    ConfigError
        Not JSON (line and reason), or nested too deeply to be a document of ours.
    """
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{where}: not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise ConfigError(f"{where}: not valid JSON here (nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise ConfigError(f"{where}: not valid JSON here ({exc})") from None


def write_json(path: Path, obj: Any) -> None:
    """Write ``obj`` as JSON through a temporary file and a rename, so a
    reader never sees half a file (NaN and infinity are refused: JSON has
    neither).

    Raises
    ------
    RecordError
        The file cannot be written (naming it and the OS's reason).
    """
    tmp = path.with_suffix(path.suffix + ".tmp")
    text = json.dumps(obj, indent=1, allow_nan=False, default=str) + "\n"
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as exc:
        raise RecordError(f"{path} cannot be written ({exc.strerror or exc})") from exc


def check_writable(path: Path, what: str) -> None:
    """Refuse, before any work, a file that could not be written at the end.

    Raises
    ------
    ConfigError
        ``path`` is a directory, or its folder does not exist or cannot be written.
    """
    path = Path(path)
    folder = path.parent
    if path.is_dir():
        raise ConfigError(f"{what} {path}: is a directory, a file name is expected")
    if not folder.is_dir():
        raise ConfigError(f"{what} {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} {path}: the folder {folder} cannot be written")


def make_directory(path: Path, what: str) -> Path:
    """``path`` as a directory (made with its parents if needed).

    Raises
    ------
    RecordError
        It cannot be made (a file is in the way, no permission): naming it and why.
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise RecordError(f"{what} {path}: a file is in the way, a folder is needed") from None
    except OSError as exc:
        raise RecordError(f"{what} {path}: cannot be made ({exc.strerror or exc})") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise RecordError(f"{what} {path}: cannot be written")
    return path
