"""Reading the files a person names on a command line (configs, scenarios, keys), safely.

Only a regular file is read (a FIFO would block the tool for ever, ``/dev/zero`` or
``/dev/urandom`` never end), and only up to a size limit; a TOML document nested deeper than the
parser can go is an error, not a ``RecursionError``; an error that quotes a value cuts it (a 50 MB
value is not echoed whole). Every refusal names the file and what to do.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

#: a config or scenario file larger than this is not one (the largest shipped is a few kB)
TEXT_LIMIT_BYTES = 4 << 20
#: an error message longer than this is cut (a value quoted in it may be anything)
MESSAGE_LIMIT = 600


def cut(msg: str, limit: int = MESSAGE_LIMIT) -> str:
    """``msg`` at most ``limit`` characters, saying how much was cut."""
    if len(msg) <= limit:
        return msg
    return f"{msg[:limit]}... ({len(msg) - limit} more characters cut)"


def safe_name(name: str, default: str = "run") -> str:
    """``name`` as one safe path component: only letters, digits, '.', '_' and '-', no leading dot,
    at most 100 characters (a scenario named "../../escaped" must not write outside ``out/``)."""
    s = "".join(c if c.isascii() and (c.isalnum() or c in "._-") else "_" for c in name).lstrip(".")[:100]
    return s or default


class CutMessage(Exception):
    """A base for the input errors: the message is cut to ``MESSAGE_LIMIT`` (it may quote a value)."""

    def __init__(self, msg: object = "", *args: object) -> None:
        super().__init__(cut(str(msg)), *args)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def read_regular(path: str | Path, error: type[Exception], what: str = "file",
                 limit: int = TEXT_LIMIT_BYTES, secret: bool = False) -> bytes:
    """The bytes of the regular file ``path`` (symlinks followed), at most ``limit``; ``error`` naming
    the file otherwise. Opened without blocking, so a FIFO is refused instead of waited on. With
    ``secret`` (a key), as ssh treats a private key: only a file of this user that no one else may
    read or write."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise error(f"{p}: cannot read the {what}: {e.strerror or e}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{p}: {_kind(st.st_mode)}, not a regular file: the {what} must be a file")
        if st.st_size > limit:
            raise error(f"{p}: {st.st_size} bytes, more than a {what} can be ({limit} bytes)")
        if secret:
            if hasattr(os, "geteuid") and st.st_uid != os.geteuid():
                raise error(f"{p}: owned by user {st.st_uid}, not by this user ({os.geteuid()}): a {what} must be "
                            f"the user's own (chown it, or use a copy of your own with mode 600)")
            if st.st_mode & 0o077:
                raise error(f"{p}: mode {stat.S_IMODE(st.st_mode):04o} lets others read or change the {what}: "
                            f"chmod 600 {p} (and treat a key others could read as known)")
        chunks, n = [], 0
        while n <= limit:
            b = os.read(fd, min(1 << 16, limit + 1 - n))
            if not b:
                break
            chunks.append(b)
            n += len(b)
        if n > limit:
            raise error(f"{p}: more than {limit} bytes, more than a {what} can be")
        return b"".join(chunks)
    except OSError as e:
        raise error(f"{p}: cannot read the {what}: {e.strerror or e}") from None
    finally:
        os.close(fd)


def parse_toml(text: str, where: str, error: type[Exception]) -> dict[str, Any]:
    """``text`` as TOML; ``error`` naming ``where`` when it is not (nesting too deep included)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise error(cut(f"{where}: not valid TOML: {e}")) from None
    except RecursionError:
        raise error(f"{where}: not valid TOML here: arrays or tables nested too deep") from None


def read_toml(path: str | Path, error: type[Exception] = ValueError, what: str = "TOML file") -> dict[str, Any]:
    """A TOML file's tables, read as ``read_regular`` does; ``error`` naming the file otherwise."""
    raw = read_regular(path, error, what)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise error(f"{path}: not UTF-8 text: the {what} must be TOML") from None
    return parse_toml(text, str(path), error)
