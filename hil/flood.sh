#!/usr/bin/env bash
# A babbling node on the SIL's own bus at RATE frames/s for 12 s, beside a realtime SIL run of the
# paper scenario (issue 30 #5): vcan0 in the vcan VM (the nodes' kernel filters drop the flood
# before Python sees it), or udp_multicast in a private network namespace (no kernel filters:
# every frame reaches each node's Python). Usage:
#   ../shared/tools/vcan-vm/run-in-vcan-vm --backend uml-sid --rw out -- hil/flood.sh vcan0 3700 out/flood-vcan0
#   unshare -n hil/flood.sh udp 3700 out/flood-udp
# SIL_ARGS: more hil.sil options (e.g. "--rt on": the nodes at SCHED_FIFO above the babbler and the
# recorder, which is what a robot's computer would do). Figures: python hil/flood_stat.py OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
BUS=$1; RATE=$2; OUT=$3
PY=${PYTHON:-.venv/bin/python}
mkdir -p "$(dirname "$OUT")"
if [ "$BUS" = udp ]; then
    ip link set lo up; ip link set lo multicast on; ip route add 224.0.0.0/4 dev lo
    export LCNAV_PRIVATE_NETNS=1
    SILBUS=udp_multicast; BABBLE=udp_multicast:239.74.163.2
else
    SILBUS=$BUS; BABBLE=socketcan:$BUS
fi
$PY -m hil.sil hil/scenarios/paper.toml --bus "$SILBUS" --mode realtime --out "$OUT" -q ${SIL_ARGS:-} > "$OUT.sil.txt" 2>&1 &
SIL=$!
sleep 4     # the nodes are up and the robot is driving
if [ "$BUS" != udp ] && command -v cangen >/dev/null 2>&1; then
    # can-utils' cangen: -g gap in ms, -n frames
    GAP=$(awk "BEGIN{printf \"%.4f\", 1000.0/$RATE}")
    N=$(awk "BEGIN{printf \"%d\", 12*$RATE}")
    cangen "$BUS" -I 0FF -L 8 -D r -g "$GAP" -n "$N" || true
    echo "{\"tool\": \"cangen\", \"rate_hz\": $RATE, \"sent\": $N}" > "$OUT.babble.json"
else
    $PY -m hil.faults babble --bus "$BABBLE" --rate "$RATE" --duration 12 > "$OUT.babble.json"
fi
wait $SIL
