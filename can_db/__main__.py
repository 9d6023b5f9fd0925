"""python -m can_db: tools for the CAN database (``busload``, ``path``)."""

from __future__ import annotations

import argparse
import sys
from importlib import resources

from can_db import cliargs
from can_db.bases import BASES, BaseConfig, ProfileError, base_from_table, build_database, dbc_path
from can_db.busload import report
from can_db.config import BusConfigError, base_table, load_bus_config


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m can_db", description="Tools for the lcnav CAN database.")
    sub = p.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("busload", help="worst-case bus load per frame and in total, from the DBC's cycle times")
    b.add_argument("-b", "--bitrate", type=cliargs.positive_int, default=500000, help="bit/s (default 500000)")
    b.add_argument("--rate", type=cliargs.rate_hz, help="control rate in Hz for the per-tick frames (default: the DBC's 100 Hz)")
    b.add_argument("--telemetry-every", type=cliargs.positive_int, default=1, help="CTRL_TELEM/CTRL_POSE every n-th tick")
    b.add_argument("--status-every", type=cliargs.positive_int, default=1, help="CTRL_STATUS every n-th tick")
    b.add_argument("--budget", type=cliargs.number(0.0, 1.0, lo_open=True), help="exit 1 when the total exceeds this fraction (e.g. 0.25)")
    b.add_argument("--base", choices=BASES, default=None, help="base profile (default: the config's, else lcnav)")
    b.add_argument("--config", help="params TOML whose [base] table (profile, node IDs, [base.ids]) describes the bus")
    b.add_argument("--lockstep", action="store_true", help="count SYNC too (the lockstep simulation's frame)")
    b.add_argument("--auth", default="", metavar="FRAMES",
                   help="comma-separated frames sent with an authenticator (e.g. WHEEL_CMD,GOAL): their *_AUTH "
                        "frames are counted")
    pp = sub.add_parser("path", help="print the path of an installed DBC file (for cantools dump/plot, candump tools)")
    pp.add_argument("--base", choices=BASES, help="the base protocol's DBC instead of lcnav's own frames (robot.dbc)")
    a = p.parse_args(argv)
    if a.cmd == "path":
        with resources.as_file(dbc_path(a.base)) as f:
            print(f)
        return 0
    if not (a.bitrate > 0) or (a.rate is not None and not (0 < a.rate <= 10000)) or a.telemetry_every < 1 \
            or a.status_every < 1 or (a.budget is not None and not (0 < a.budget <= 1)):
        p.error("--bitrate must be > 0, --rate in (0, 10000], --telemetry-every and --status-every >= 1, "
                "--budget in (0, 1]")
    try:
        cfg = _base_config(a.config)
        if a.base:
            cfg = base_from_table({**base_table(cfg), "profile": a.base})
        db = build_database(cfg)
    except (ProfileError, BusConfigError, OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    auth = {x.strip() for x in a.auth.split(",") if x.strip()}
    unknown = sorted(x for x in auth if f"{x}_AUTH" not in {m.name for m in db.messages})
    if unknown:
        p.error(f"--auth: no authenticator frame for {', '.join(unknown)} on this bus")
    text, total = report(db, a.bitrate, a.rate, a.telemetry_every, a.status_every, frozenset(auth), a.lockstep)
    print(text)
    if a.budget is not None and total > a.budget:
        print(f"over budget: {100 * total:.2f} % > {100 * a.budget:.2f} %", file=sys.stderr)
        return 1
    return 0


def _base_config(path: str | None) -> BaseConfig:
    if path is None:
        return BaseConfig()
    return load_bus_config(path)[0]


if __name__ == "__main__":
    sys.exit(main())
