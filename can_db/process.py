"""Process settings both nodes share (controller and simulated base): real-time scheduling.

A fixed-period node on a busy machine is preempted by whatever else is runnable; under
SCHED_OTHER two spinning processes on two cores delay a 10 ms loop by tens of milliseconds, which
the base's timeouts then see as a lost partner. SCHED_FIFO puts the loop ahead of every
SCHED_OTHER task (the kernel's RT throttling still leaves them 5 % of each second).
"""

from __future__ import annotations

import gc
import os
import warnings


def request_realtime(cpu: int | None = None, priority: int = 50) -> list[str]:
    """SCHED_FIFO, CPU affinity and gc.freeze(); returns warnings for what was not permitted."""
    notes = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError, AttributeError) as e:
        notes.append(f"SCHED_FIFO not permitted ({e}); running SCHED_OTHER")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, AttributeError) as e:
            notes.append(f"CPU affinity {cpu} not permitted ({e})")
    gc.collect()
    gc.freeze()
    for n in notes:
        warnings.warn(n, RuntimeWarning, stacklevel=2)
    return notes


def cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def realtime_helps() -> bool:
    """Would SCHED_FIFO for a SIL run's nodes help here: permitted, and at least two CPUs. On one CPU
    the nodes at SCHED_FIFO leave the run's other processes (the fault forwarder, the bus recorder,
    a tool taking a link down) the kernel's 5 % of RT throttling: measured in the one-vCPU VM, the
    forwarder fell behind until the run timed out."""
    return cpus() >= 2 and realtime_permitted()


def realtime_permitted() -> bool:
    """Can this process's children get SCHED_FIFO? (Tried on this process and undone.)"""
    try:
        old = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        os.sched_setscheduler(0, old[0], old[1])
        return True
    except (PermissionError, OSError, AttributeError):
        return False
