#!/bin/bash
# A busy bus as the kernel makes it, for the back-pressure runs of docs/deploy.md ("Measured").
# Run inside the vcan VM (it changes vcan0):
#   ../shared/tools/vcan-vm/run-in-vcan-vm --rw OUTDIR -- hil/busy_bus.sh MODE PROFILE OUTDIR
# MODE: free | tbf (125 kbit/s token bucket + a background sender) | enobufs (the same with a
# 10-frame queue: the kernel refuses frames) | tight (100 kbit/s, 10-frame queue, no other sender).
# PROFILE: lcnav | odrive | agilex. Then read OUTDIR/summary.json (sil.controller_stats: send_errors,
# reports_shed; link.tx_full), OUTDIR/controller.csv (FaultBits bit 9: link down) and the plant's
# watchdog_trips in OUTDIR/plant/summary.json. SIL_ARGS (e.g. "--rt on") is passed to hil.sil.
set -u
MODE=${1:?MODE}; PROFILE=${2:?PROFILE}; OUT=${3:?OUTDIR}
cd "$(dirname "$0")/.."
case $MODE in
  free) ;;
  tbf) tc qdisc add dev vcan0 root tbf rate 125kbit burst 256 latency 2ms
       (cangen vcan0 -g 4 -I 7F0 -L 8 -D r -i &) ;;
  enobufs) ip link set vcan0 txqueuelen 10; tc qdisc add dev vcan0 root tbf rate 125kbit burst 256 limit 160
       (cangen vcan0 -g 4 -I 7F0 -L 8 -D r -i &) ;;
  tight) ip link set vcan0 txqueuelen 10; tc qdisc add dev vcan0 root tbf rate 100kbit burst 256 limit 160 ;;
  *) echo "unknown MODE $MODE" >&2; exit 2 ;;
esac
timeout 300 .venv/bin/python -m hil.sil hil/scenarios/paper.toml --base "$PROFILE" --bus vcan0 --mode realtime --out "$OUT" -q ${SIL_ARGS:-}
rc=$?
tc -s qdisc show dev vcan0 | head -3
pkill cangen 2>/dev/null
exit $rc
