"""CTRL_STATUS.FaultBits: what went wrong at a tick, as the controller's shell saw it (see robot.dbc).

Only staleness (bits 0-1), a base that is not ready or faulted (8) and a non-finite command (7)
put the controller in SAFE_STOP; the others report a frame that was rejected or lost, which the
staleness rules then judge: one bad frame is not a reason to stop, data that is too old is.
"""

FAULT_ENC_STALE = 1 << 0      #: base feedback older than the stale limit
FAULT_RANGE_STALE = 1 << 1    #: range scan older than the stale limit
FAULT_ENC_REJECTED = 1 << 2   #: a base feedback frame failed E2E, the authenticator or plausibility
FAULT_RANGE_REJECTED = 1 << 3  #: a range frame failed E2E
FAULT_GOAL = 1 << 4           #: a goal was rejected (E2E, authenticator, plausibility)
FAULT_MALFORMED = 1 << 5      #: a frame that does not decode (unknown ID, DLC) was seen
FAULT_OVERRUN = 1 << 6        #: this tick started after its deadline
FAULT_NONFINITE = 1 << 7      #: the core produced a non-finite command: zero sent instead
FAULT_BASE = 1 << 8           #: the base is not ready or reports a fault (CTRL_FAULT has the details)
FAULT_BUS = 1 << 9            #: a send or receive on the bus failed (the link is down)
FAULT_LOST = 1 << 10          #: frames lost (an accepted E2E counter jump), or a scan used with beams missing
#: the controller is missing most of its deadlines (``runtime.overload_missed_ratio``): beyond CTRL_STATUS's
#: 11 bits (its CTRL_STATUS shows bit 6, overrun); CTRL_FAULT names it (source 14, overload)
FAULT_OVERLOAD = 1 << 11
#: another node sends on the controller's command IDs (beyond CTRL_STATUS's 11 bits, as overload;
#: CTRL_FAULT names it: source 15, the ID in Code, the count in State)
FAULT_FOREIGN = 1 << 12

#: the CAN controller reports bus-off or error-passive (SocketCAN error frames), or the bus came back and no
#: fresh feedback has arrived since (beyond CTRL_STATUS's 11 bits; CTRL_FAULT names it: source 16 or 17)
FAULT_BUS_STATE = 1 << 13

#: the node's freshness state cannot be written (disk full, read-only, gone): no frame is accepted above
#: the ceiling on disk and no block reserved (beyond CTRL_STATUS's 11 bits; CTRL_FAULT names it: source 18)
FAULT_FRESHNESS = 1 << 14

STOPPING = FAULT_ENC_STALE | FAULT_RANGE_STALE | FAULT_BASE | FAULT_NONFINITE | FAULT_OVERLOAD | FAULT_FOREIGN \
    | FAULT_BUS_STATE | FAULT_FRESHNESS

# the names that older code used for bits 2 and 3
FAULT_ENC_E2E = FAULT_ENC_REJECTED
FAULT_RANGE_E2E = FAULT_RANGE_REJECTED
