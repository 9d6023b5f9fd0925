"""Machine-independent counts of a tick: the objects it leaves and creates, the instructions it runs.

In process, always (``step_objects``): per call of the core step, the pymalloc blocks and the
garbage-collected containers still allocated when it returns (``sys.getallocatedblocks`` and
``gc.get_count`` deltas, the collector off): what the step hands back new each tick and drops a
tick later. They are the same on every machine for the same build and inputs.

Under valgrind, where it is installed (``callgrind``): exact figures per tick, on the paper run at
100 Hz by default, the collector off as above:

- the loop (both nodes, the codec, the plant, the harness's records): two runs of different length
  from the same start (5 and 10 simulated s), differenced, so start-up and import cancel out: the
  mean tick between the two ends;
- the step: the same two runs with callgrind collecting only inside the compiled step's entry
  point (``--toggle-collect``), differenced over the same ticks;
- the objects created (calls of ``_Py_NewReference``, which every new object passes in CPython
  3.11, free-listed floats and tuples included), the floats boxed (``PyFloat_FromDouble``, the
  loop only) and the containers made for the garbage collector (``_PyObject_GC_Link``).

``python -m hil.counts [SOURCE] [--rate HZ]`` prints them as JSON; ``hil.bench step
--instructions`` adds them to its report.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any

PAPER = "hil/scenarios/paper.toml"
#: the CPython functions whose calls are counted (3.11; a build where one is inlined reports None)
COUNTED = {"objects_created": "_Py_NewReference", "floats_boxed": "PyFloat_FromDouble",
           "gc_containers": "_PyObject_GC_Link"}
ROOT = Path(__file__).resolve().parent.parent


def step_objects(source: str, rate: float, time_limit_s: float | None = None) -> dict[str, list[int]]:
    """Per step of an in-process run: pymalloc blocks and GC containers held new at its return, and
    whether a new scan came with it (``scan``: 1, or 0 for a tick between scans)."""
    import firmware_py.node as node_mod
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import load_source
    sc = load_source(source)
    params = controller_params(sc)
    blocks: list[int] = []
    containers: list[int] = []
    scan: list[int] = []
    real = node_mod.step
    allocated, count = sys.getallocatedblocks, gc.get_count

    def counted(*a):
        b0, g0 = allocated(), count()[0]
        r = real(*a)
        blocks.append(allocated() - b0)
        containers.append(count()[0] - g0)
        scan.append(int(a[2].ranges_m is not None))
        return r
    node_mod.step = counted
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()                # a collection inside a step would subtract what others left
    try:
        run_closed_loop(sc, params, rate, time_limit_s)
    finally:
        node_mod.step = real
        if enabled:
            gc.enable()
    return {"blocks": blocks, "containers": containers, "scan": scan}


def summarize_objects(o: dict[str, list[int]]) -> dict[str, Any]:
    def q(v: list[int], f: float) -> int | None:
        return sorted(v)[min(len(v) - 1, int(f * len(v)))] if v else None
    return {k: {"p50": q(v, 0.5), "p99": q(v, 0.99), "max": max(v, default=None)} for k, v in o.items() if k != "scan"}


# -- callgrind ----------------------------------------------------------------------------------

def step_symbol() -> str | None:
    """The C entry point of the compiled ``step`` (Cython's wrapper), or None (pure build, no nm)."""
    from firmware_py.core import step as step_mod
    so = getattr(step_mod, "__file__", "") or ""
    if not so.endswith(".so") or shutil.which("nm") is None:
        return None
    out = subprocess.run(["nm", so], capture_output=True, text=True, check=False).stdout
    for line in out.splitlines():
        name = line.split()[-1] if line.split() else ""
        if re.fullmatch(r"__pyx_pw_\d+firmware_py_4core_4step_\d+step", name):
            return name
    return None


def parse_callgrind(path: Path) -> tuple[int, Counter, Counter]:
    """(instructions collected, calls per called function, own instructions per function) from a
    callgrind output file. The calls are counted whatever the collection state (callgrind counts
    calls outside a ``--toggle-collect`` region too); the instructions are only those collected."""
    names: dict[str, str] = {}
    calls: Counter = Counter()
    own: Counter = Counter()
    total = 0
    fn = callee = None
    after_call = False
    for line in path.read_text(errors="replace").splitlines():
        if not line:
            continue
        c = line[0]
        if c.isdigit() or c in "+-*":
            if after_call:
                after_call = False          # the inclusive cost of the call just named
            else:
                parts = line.split()
                if len(parts) > 1:
                    own[fn] += int(parts[1])
            continue
        if line.startswith(("fn=", "cfn=")):
            m = re.match(r"(c?fn)=\((\d+)\)(?: (.*))?", line)
            if m:
                kind, i, n = m.groups()
                if n:
                    names[i] = n.strip()
                if kind == "cfn":
                    callee = names.get(i)
                else:
                    fn = names.get(i)
            continue
        if line.startswith("calls="):
            calls[callee] += int(line.split("=", 1)[1].split()[0])
            after_call = True
        elif line.startswith(("summary:", "totals:")):
            total = max(total, int(line.split(":", 1)[1].split()[0]))
    return total, calls, own


def _callgrind(source: str, rate: float, seconds: float, out: Path, toggle: str | None) -> tuple[int, Counter, Counter, int]:
    cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}"]
    if toggle:
        cmd.append(f"--toggle-collect={toggle}")
    cmd += [sys.executable, "-m", "hil.counts", "_run", source, "--rate", str(rate), "--seconds", str(seconds)]
    env = {**os.environ, "PYTHONHASHSEED": "0"}
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"callgrind run failed (exit {r.returncode}): {r.stderr.strip().splitlines()[-1:]}")
    ticks = int(r.stdout.split()[0])
    total, calls, own = parse_callgrind(out)
    return total, calls, own, ticks


def callgrind(source: str = PAPER, rate: float = 100.0, seconds: tuple[float, float] = (5.0, 10.0)) -> dict[str, Any]:
    """Instructions and objects per tick of the step and of the loop (see the module docstring)."""
    if shutil.which("valgrind") is None:
        return {"available": False, "why": "valgrind is not installed (apt-get install valgrind)"}
    rep: dict[str, Any] = {"available": True, "world": source, "rate_hz": rate}
    with tempfile.TemporaryDirectory() as d:
        t_a, c_a, _, n_a = _callgrind(source, rate, seconds[0], Path(d) / "a.out", None)
        t_b, c_b, o_b, n_b = _callgrind(source, rate, seconds[1], Path(d) / "b.out", None)
        n = n_b - n_a
        loop = {"ticks": n, "instructions": round((t_b - t_a) / n)}
        for k, fn in COUNTED.items():
            loop[k] = round((c_b.get(fn, 0) - c_a.get(fn, 0)) / n, 1) if fn in c_b else None
        rep["loop"] = loop
        sym = step_symbol()
        if sym is None:
            rep["step"] = {"why": "the step is not compiled here (no entry point to collect in)"}
        else:
            s_a, _, os_a, _ = _callgrind(source, rate, seconds[0], Path(d) / "sa.out", sym)
            s_b, _, os_b, _ = _callgrind(source, rate, seconds[1], Path(d) / "sb.out", sym)
            step: dict[str, Any] = {"ticks": n, "instructions": round((s_b - s_a) / n)}
            # calls are counted outside the collected region too, so the step's are its collected
            # own instructions in the function over that function's cost per call in the full run
            # (constant: 9 for _Py_NewReference, 20 for _PyObject_GC_Link on 3.11); floats take
            # two paths (free list or not) of different cost, so they are the loop's figure only
            for k, fn in COUNTED.items():
                per_call = o_b.get(fn, 0) / c_b[fn] if c_b.get(fn) else 0.0
                step[k] = round((os_b.get(fn, 0) - os_a.get(fn, 0)) / per_call / n, 1) \
                    if per_call and k != "floats_boxed" else None
            rep["step"] = step
    return rep


def _run(source: str, rate: float, seconds: float) -> None:
    """The child run under valgrind: the in-process loop, the collector off, the ticks printed."""
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import load_source
    sc = load_source(source)
    params = controller_params(sc)
    gc.collect()
    gc.disable()
    r = run_closed_loop(sc, params, rate, seconds)
    print(len(r.records), r.outcome)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["_run"]:
        p = argparse.ArgumentParser(prog="python -m hil.counts _run")
        p.add_argument("source")
        p.add_argument("--rate", type=float, default=100.0)
        p.add_argument("--seconds", type=float, required=True)
        a = p.parse_args(argv[1:])
        _run(a.source, a.rate, a.seconds)
        return 0
    from can_db import cliargs
    p = argparse.ArgumentParser(prog="python -m hil.counts", description=__doc__.splitlines()[0])
    p.add_argument("source", nargs="?", default=PAPER, help="a scenario file or FAMILY:SEED (default: paper)")
    p.add_argument("--rate", type=cliargs.positive, default=100.0, help="control rate, Hz (default 100)")
    p.add_argument("--no-callgrind", action="store_true", help="the in-process object counts only")
    a = p.parse_args(argv)
    from hil.worlds import load_source
    try:
        load_source(a.source)
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rep: dict[str, Any] = {"world": a.source, "rate_hz": a.rate,
                           "step_objects": summarize_objects(step_objects(a.source, a.rate))}
    if not a.no_callgrind:
        rep["callgrind"] = callgrind(a.source, a.rate)
    print(json.dumps(rep, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
