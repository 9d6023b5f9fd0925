"""The figures of a ``hil/flood.sh`` run: the flood, the controller's periods, its stops while the robot
drove, the plant's late and stalled periods (issue 30 #5)."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path


def stat(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    si = s["sil"]
    cs = si["controller_stats"] or {}
    rows = list(csv.DictReader((out / "controller.csv").open()))
    moving = [r for r in rows if r["mode"] != "SAFE_STOP"]
    k0, k1 = (int(moving[0]["tick"]), int(moving[-1]["tick"])) if moving else (0, -1)
    mid = [r for r in rows if k0 <= int(r["tick"]) <= k1]
    babble = json.loads(Path(f"{out}.babble.json").read_text())
    return {"outcome": s["outcome"], "time_s": s["time_s"], "flood": babble, "controller_ticks": cs.get("ticks"),
            "overruns": cs.get("overruns"), "skipped": cs.get("skipped"), "frames_of_no_node": cs.get("malformed"),
            "safe_stop_while_driving": sum(r["mode"] == "SAFE_STOP" for r in mid), "ticks_while_driving": len(mid),
            "plant_late_periods": si.get("plant_late_periods"), "plant_stalled_periods": si.get("plant_stalled_periods")}


if __name__ == "__main__":
    for a in sys.argv[1:]:
        print(a, json.dumps(stat(Path(a))))
