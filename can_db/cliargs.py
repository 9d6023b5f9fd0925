"""argparse value types shared by every tool: each numeric option is finite and in range.

A bad value is an argparse error, so it exits 2 with "argument --rate: ..." naming the option, and
no traceback (``--rate 0`` used to give a ZeroDivisionError in some tools, ``--goal inf`` a robot
driving at full speed forever). Here, beside the codec, because both the controller and the plant
use them and neither may import the other.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Callable


def _number(text: str, kind: type = float) -> float:
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
    if kind is float and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
           kind: type = float) -> Callable[[str], float]:
    """A finite number (or integer) in [lo, hi] (bounds open where asked; None: unbounded)."""
    def parse(text: str) -> float:
        v = _number(text, kind)
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '>='} {lo:g}, got {text}")
        if hi is not None and (v > hi or (hi_open and v == hi)):
            raise argparse.ArgumentTypeError(f"must be {'<' if hi_open else '<='} {hi:g}, got {text}")
        return v
    parse.__name__ = "number"
    return parse


finite = number()
positive = number(0.0, lo_open=True)
non_negative = number(0.0)
rate_hz = number(0.1, 10000.0)   #: a control or plant rate: a period of 0.1 ms to 10 s
positive_int = number(1, kind=int)
non_negative_int = number(0, kind=int)
priority = number(1, 99, kind=int)


#: exit codes, one meaning each (README: Exit codes)
EXIT_OK, EXIT_CHECK, EXIT_BAD_INPUT, EXIT_NO_BUS, EXIT_FRESHNESS, EXIT_OUTPUT = 0, 1, 2, 3, 4, 5
MIN_FREE_BYTES = 16 << 20   #: an output folder with less free space than this is refused before the run


def _free_bytes(path: Path) -> int | None:
    try:
        st = os.statvfs(path)
    except OSError:
        return None
    return st.f_bavail * st.f_frsize


def check_out_dir(parser: argparse.ArgumentParser, path: Path | None, option: str = "--out") -> None:
    """--out must be a directory this process can create and write, with room, checked before any work
    starts: a symlink loop, a place the kernel refuses (sysfs, a read-only mount) or a full disk is a
    usage error (exit 2), never a traceback after the run. The probe is removed again: a run refused
    for bad input leaves nothing behind."""
    if path is None:
        return
    try:
        real = path.absolute().resolve(strict=False)
    except (OSError, RuntimeError) as e:     # a symlink loop (RuntimeError before Python 3.13)
        parser.error(f"{option}: {path}: {getattr(e, 'strerror', None) or e}")
    if real.exists() and not real.is_dir():
        parser.error(f"{option}: {path} exists and is not a directory")
    parent = real
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        parser.error(f"{option}: {parent} is not a directory, {path} cannot be created")
    made: list[Path] = []
    try:
        q = real
        todo = []
        while not q.exists():
            todo.append(q)
            q = q.parent
        for d in reversed(todo):
            d.mkdir()
            made.append(d)
        probe = real / ".lcnav-write-probe"
        with open(probe, "wb") as f:
            f.write(b"x")
            f.flush()
            os.fsync(f.fileno())
        probe.unlink()
    except OSError as e:
        parser.error(f"{option}: cannot write to {path}: {e.strerror or e}")
    finally:
        for d in reversed(made):
            try:
                d.rmdir()
            except OSError:
                pass
    free = _free_bytes(parent)
    if free is not None and free < MIN_FREE_BYTES:
        parser.error(f"{option}: {path}: only {free >> 20} MiB free there (a run needs at least "
                     f"{MIN_FREE_BYTES >> 20} MiB for its trace and logs)")


def check_out_file(parser: argparse.ArgumentParser, path: Path | None, option: str) -> None:
    """A file option (--record, --stats): not a directory, in a writable directory, and writable now
    (a byte written and flushed: /dev/full, a full disk or a read-only mount is refused before the run;
    an existing file is left as it was)."""
    if path is None:
        return
    if path.is_dir():
        parser.error(f"{option}: {path} is a directory")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        parser.error(f"{option}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK) and not (path.exists() and os.access(path, os.W_OK)):
        parser.error(f"{option}: cannot write to {parent}")
    existed = path.exists()
    try:
        with open(path, "ab") as f:
            if not existed or not path.is_file():
                f.write(b"\n")
                f.flush()
                os.fsync(f.fileno()) if path.is_file() else None
    except OSError as e:
        parser.error(f"{option}: cannot write {path}: {e.strerror or e}")
    if not existed:
        try:
            path.unlink()
        except OSError:
            pass


# -- what a tool says on stderr -------------------------------------------------------------------

class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is at the time (a test's capture, a redirected stream)."""

    def __init__(self) -> None:
        super().__init__()

    @property  # type: ignore[override]
    def stream(self):  # noqa: D401 - the property argparse-style tools need
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def add_verbosity(parser: argparse.ArgumentParser) -> None:
    """-v / -q for every tool: what it says on stderr (progress, notices, warnings, errors) goes
    through ``logging`` at INFO by default; a tool's result and its READY line stay on stdout."""
    g = parser.add_argument_group("what the tool says on stderr")
    g.add_argument("-v", "--verbose", action="count", default=0, help="more: -v adds what the tool does step by step (debug)")
    g.add_argument("-q", "--quiet", action="count", default=0,
                   help="less: -q no progress or information (warnings and errors only), -qq errors only")


def setup_logging(args: argparse.Namespace | None = None, verbose: int = 0, quiet: int = 0) -> logging.Logger:
    """The ``lcnav`` loggers' level from -v/-q (INFO by default), one handler on stderr, message
    only (the tools' lines read as before). Idempotent: a tool's ``main`` may run many times in a
    process (the tests)."""
    if args is not None:
        verbose, quiet = getattr(args, "verbose", 0) or 0, getattr(args, "quiet", 0) or 0
    level = min(max(logging.INFO - 10 * verbose + 10 * quiet, logging.DEBUG), logging.CRITICAL)
    root = logging.getLogger("lcnav")
    root.setLevel(level)
    if not any(isinstance(h, _StderrHandler) for h in root.handlers):
        h = _StderrHandler()
        h.setFormatter(logging.Formatter("%(message)s"))
        root.addHandler(h)
    root.propagate = False
    return root


class Interrupted(threading.Event):
    """Set by SIGTERM or SIGINT: the run ends with its summary, never a traceback (exit 128 + signal)."""

    signal_name = ""
    signum = 0

    def install(self) -> None:
        def on_signal(signum, _frame) -> None:
            if not self.is_set():
                self.signum, self.signal_name = signum, signal.Signals(signum).name
                logging.getLogger("lcnav").warning(f"{self.signal_name}: stopping the run (the summary is still written)")
            self.set()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
