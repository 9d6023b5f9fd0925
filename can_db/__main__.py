"""python -m can_db: tools for the CAN database (``busload``, ``path``)."""

from __future__ import annotations

import argparse
import sys
from importlib import resources

from can_db import DBC_NAME, load_database
from can_db.busload import report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m can_db", description="Tools for the lcnav CAN database.")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("busload", help="worst-case bus load per frame and in total, from the DBC's cycle times")
    b.add_argument("-b", "--bitrate", type=int, default=500000, help="bit/s (default 500000)")
    b.add_argument("--rate", type=float, help="control rate in Hz for the per-tick frames (default: the DBC's 100 Hz)")
    b.add_argument("--telemetry-every", type=int, default=1, help="CTRL_TELEM/CTRL_POSE every n-th tick")
    b.add_argument("--status-every", type=int, default=1, help="CTRL_STATUS every n-th tick")
    b.add_argument("--budget", type=float, help="exit 1 when the total exceeds this fraction (e.g. 0.25)")
    sub.add_parser("path", help="print the path of the installed DBC file (for cantools dump/plot, candump tools)")
    a = p.parse_args(argv)
    if a.cmd == "path":
        with resources.as_file(resources.files("can_db").joinpath(DBC_NAME)) as f:
            print(f)
        return 0
    if a.bitrate <= 0 or (a.rate is not None and a.rate <= 0) or a.telemetry_every < 1 or a.status_every < 1:
        p.error("--bitrate and --rate must be > 0, --telemetry-every and --status-every >= 1")
    text, total = report(load_database(), a.bitrate, a.rate, a.telemetry_every, a.status_every)
    print(text)
    if a.budget is not None and total > a.budget:
        print(f"over budget: {100 * total:.2f} % > {100 * a.budget:.2f} %", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
