"""python -m can_db: tools for the CAN database (``busload``, ``path``) and the key material
(``keygen``, ``resync``, ``freshness``)."""

from __future__ import annotations

import argparse
import logging
import sys
from importlib import resources

from can_db import cliargs
from can_db.bases import BASES, BaseConfig, ProfileError, base_from_table, build_database, dbc_path
from can_db.busload import report
from can_db.config import BusConfigError, base_table, load_bus_config


log = logging.getLogger("lcnav.candb")   #: what the tool says on stderr (-v/-q)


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
    wb = sub.add_parser("dbc", help="write the whole bus as one DBC (lcnav's frames and the base protocol's, with "
                                    "the config's node IDs): what cantools decode/plot and SavvyCAN need for a bus.log")
    wb.add_argument("--base", choices=BASES, default=None, help="base profile (default: the config's, else lcnav)")
    wb.add_argument("--config", help="params TOML whose [base] table (profile, node IDs, [base.ids]) describes the bus")
    wb.add_argument("--out", help="file to write (default: stdout)")
    k = sub.add_parser("keygen", help="make a 128-bit key (mode 600) and the fresh freshness state of each role")
    k.add_argument("key_file", help="the key file to create (refused if it exists)")
    k.add_argument("--roles", default="controller,base", help="comma-separated roles whose state is made beside "
                                                                "the key (default controller,base)")
    r = sub.add_parser("resync", help="explicit resynchronisation of one node's freshness state (README: Who may "
                                      "command the robot): a fresh state that keeps its sending counter; the "
                                      "receivers take their references from the handshake and the goal challenges, "
                                      "so no recorded frame is accepted")
    r.add_argument("key_file")
    r.add_argument("--role", required=True, choices=("controller", "base"), help="the node whose state is reset")
    r.add_argument("--state", help="the state file (default <key_file>.<role>.fv, as [security] freshness_file)")
    r.add_argument("--tx-start", type=cliargs.positive_int, metavar="N",
                   help="the sending counter's next value when the old state is lost: above every value this node "
                        "ever sent (its peers' state files show the last they accepted: 'freshness' prints them)")
    f = sub.add_parser("freshness", help="print a node's freshness state (no secret in it)")
    f.add_argument("state_file")
    for _sp in sub.choices.values():
        cliargs.add_verbosity(_sp)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    if a.cmd in ("keygen", "resync", "freshness"):
        return _keys(a)
    if a.cmd == "path":
        with resources.as_file(dbc_path(a.base)) as f:
            print(f)
        return 0
    if a.cmd == "dbc":
        try:
            cfg = _base_config(a.config)
            if a.base:
                cfg = base_from_table({**base_table(cfg), "profile": a.base})
            text = build_database(cfg).as_dbc_string()
        except (ProfileError, BusConfigError, OSError, ValueError) as e:
            log.error(f"error: {e}")
            return 2
        if a.out:
            try:
                with open(a.out, "w", encoding="utf-8") as f:
                    f.write(text)
            except OSError as e:
                log.error(f"error: {a.out}: cannot write: {e.strerror or e}")
                return 2
            log.info(f"{cfg.profile} bus, {text.count(chr(10) + 'BO_ ')} messages -> {a.out}")
        else:
            sys.stdout.write(text)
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
        log.error(f"error: {e}")
        return 2
    auth = {x.strip() for x in a.auth.split(",") if x.strip()}
    unknown = sorted(x for x in auth if f"{x}_AUTH" not in {m.name for m in db.messages})
    if unknown:
        p.error(f"--auth: no authenticator frame for {', '.join(unknown)} on this bus")
    text, total = report(db, a.bitrate, a.rate, a.telemetry_every, a.status_every, frozenset(auth), a.lockstep)
    print(text)
    if a.budget is not None and total > a.budget:
        log.error(f"over budget: {100 * total:.2f} % > {100 * a.budget:.2f} %")
        return 1
    return 0


def _keys(a: argparse.Namespace) -> int:
    import os
    import secrets
    from pathlib import Path

    from can_db import secoc
    try:
        if a.cmd == "keygen":
            roles = [x.strip() for x in a.roles.split(",") if x.strip()]
            if not roles or any(not x.isidentifier() for x in roles):
                log.error(f"error: --roles: expected names such as controller,base, got {a.roles!r}")
                return 2
            kp = Path(a.key_file)
            states = [Path(f"{kp}.{role}.fv") for role in roles]
            for q in (kp, *states):
                if q.exists() or q.is_symlink():
                    log.error(f"error: {q}: exists; keygen never replaces a key or a state")
                    return 2
            if not kp.parent.is_dir():
                log.error(f"error: {kp.parent}: no such directory (make it first: mkdir -p {kp.parent}); "
                          f"keygen writes the key and its state files there")
                return 2
            try:
                fd = os.open(kp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
                with os.fdopen(fd, "w") as out:
                    out.write(secrets.token_hex(16) + "\n")
            except OSError as e:
                log.error(f"error: {kp}: cannot write the key: {e.strerror or e}")
                return 2
            key = secoc.load_key(kp)
            for q, role in zip(states, roles):
                secoc.new_state(q, key, role=role)
            print(f"{kp} (key id {secoc.key_id(key)}), " + ", ".join(map(str, states)))
            return 0
        if a.cmd == "resync":
            key = secoc.load_key(a.key_file)
            path = Path(a.state or f"{a.key_file}.{a.role}.fv")
            tx = a.tx_start
            if tx is None:
                try:
                    tx = secoc.read_state(path, key).tx_next
                except secoc.FreshnessError as e:
                    try:   # an earlier version's file: its sending counter is still good
                        tx = int(path.read_text().strip())
                        if tx < 1:
                            raise ValueError
                    except (OSError, ValueError):
                        log.error(f"error: the sending counter cannot be kept ({e}); give --tx-start N above every "
                                  "value this node sent, or make a new key")
                        return 2
            secoc.new_state(path, key, tx_next=tx, replace=True, role=a.role)
            print(f"{path}: resynchronised: sending from {tx}; the references come from the next handshake")
            return 0
        st = secoc.parse_state(secoc.files.read_regular(a.state_file, secoc.FreshnessError, "freshness state file",
                                                        limit=64 * 1024).decode("utf-8", "replace"), a.state_file)
        print(f"key id {st.key_id}\nrole {st.role or '(not named: an earlier version)'}\nnext block {st.tx_next}\n"
              + ("clean stop" if st.clean else "not stopped cleanly (the ceilings were written ahead)"))
        for fid, v in sorted(st.rx.items()):
            print(f"accepted 0x{fid:03X} up to {v}")
        return 0
    except secoc.SecurityError as e:
        log.error(f"error: {e}")
        return 2


def _base_config(path: str | None) -> BaseConfig:
    if path is None:
        return BaseConfig()
    return load_bus_config(path)[0]


if __name__ == "__main__":
    sys.exit(main())
