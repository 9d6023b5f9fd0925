"""python -m hil.campaign: many seeded worlds in-process, on a local pool or a Dask cluster; results kept.

Every world comes from its family and seed alone (``hil.worlds``: ``easy``, or ``hard`` rooms with
walls, gaps, targets near obstacles), so a campaign is reproducible and a failing seed can be rerun
on its own with ``--first SEED --count 1``. Each run's row goes to OUT/results.sqlite as it finishes;
``--resume`` continues an interrupted campaign, ``compare A B`` compares two.
"""

from __future__ import annotations

import argparse
import logging
import json
import os
import shlex
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from can_db import cliargs
from hil.campaign.engine import CampaignSpec, execute, point_report
from hil.campaign.executors import SchedulerError, make_executor
from hil.campaign.points import PointError, check_key, grid, parse_sweep, parse_value, point_hash, validate
from hil.campaign.progress import Progress
from hil.campaign.stats import compare, format_compare, format_report, sweep_table
from hil.campaign.store import FILENAME, ResultStore, StoreError
from hil.worlds import FAMILIES

EPILOG = """\
sweeps and settings (KEY: rate, controller.KEY, runtime.KEY, robot.KEY; values are TOML literals or bare words):
  --sweep controller.gain=constant,paper,discrete --sweep rate=10,20,50,100,200
  --set robot.range_noise_std_m=0.01
compare two campaigns (outcome rates with 95 % intervals, per feature, paired seeds):
  python -m hil.campaign compare OUT_A OUT_B
on a Dask cluster (README: "Campaigns", engines):
  --scheduler tcp://HOST:8786
exit status: 0 done; 1 the engine failed mid-campaign (a worker or the scheduler lost); 2 bad input
(also: a scheduler that cannot be reached, an existing store without --resume); 130 interrupted
(Ctrl-C); 143 terminated (SIGTERM, as a batch scheduler or systemd stops a job).
After 1, 130 or 143 every finished run is kept and the command that resumes is printed. A run that
raises is not an engine failure: it is a row with outcome "error", counted in the report."""


log = logging.getLogger("lcnav.campaign")   #: what the tool says on stderr (-v/-q)


def _cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m hil.campaign", description=__doc__.splitlines()[0],
                                epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--family", choices=FAMILIES, default="easy", help="world family (default easy)")
    p.add_argument("--first", type=cliargs.non_negative_int, default=0, help="first seed (default 0)")
    p.add_argument("--count", type=cliargs.positive_int, default=200, help="worlds per grid point (default 200)")
    p.add_argument("--gain", choices=("constant", "paper", "discrete"), help="= --set controller.gain=G")
    p.add_argument("--perception", choices=("ranges", "oracle"), help="= --set controller.perception=P")
    p.add_argument("--velocity-law", choices=("bounded", "paper"), help="= --set controller.velocity_law=L")
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ", help="control rate (default 100)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a setting for every run, repeatable")
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="run the grid of all swept values, repeatable (the first varies slowest)")
    p.add_argument("--jobs", type=cliargs.positive_int, default=_cpus(),
                   help=f"local worker processes (default: the CPUs this process may use, here {_cpus()})")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask distributed scheduler (tcp://HOST:PORT)")
    p.add_argument("--scheduler-timeout", type=cliargs.positive, default=30.0, metavar="S",
                   help="give up connecting to --scheduler after S seconds (default 30)")
    p.add_argument("--out", type=Path, help="campaign directory: results.sqlite, campaign.json "
                                            "(default out/campaign/FAMILY-FIRST-COUNT-HASH)")
    p.add_argument("--resume", action="store_true", help="continue the campaign in --out: run only the missing rows")
    p.add_argument("--progress", choices=("auto", "bar", "lines", "none"), default="auto",
                   help="auto: a bar on a terminal, else a line every --progress-every seconds")
    p.add_argument("--progress-every", type=cliargs.non_negative, default=10.0, metavar="S")
    p.add_argument("--report", type=Path, metavar="DIR", help="write DIR/report.html with its PNGs")
    p.add_argument("--report-worst", type=cliargs.non_negative_int, default=4, metavar="N",
                   help="maps of the N worst worlds per grid point in the report (re-run from their seeds; default 4)")
    p.add_argument("--plot-failures", type=cliargs.non_negative_int, default=0, metavar="N",
                   help="re-run the first N failed worlds (deterministic) and draw each, OUT/failure_SEED.png")
    return p


def base_point(a: argparse.Namespace) -> dict[str, Any]:
    point: dict[str, Any] = {"rate": a.rate}
    for k, v in (("gain", a.gain), ("perception", a.perception), ("velocity_law", a.velocity_law)):
        if v:
            point[f"controller.{k}"] = v
    for s in a.set:
        key, sep, val = s.partition("=")
        if not sep or not val.strip():
            raise PointError(f"--set {s!r}: expected KEY=VALUE")
        check_key(key.strip())
        point[key.strip()] = parse_value(val.strip())
    return point


class Terminated(BaseException):
    """SIGTERM during a campaign: handled as Ctrl-C is (a BaseException, so no ``except Exception``
    inside the engine swallows it)."""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["compare"]:
        return compare_main(argv[1:])
    p = parser()
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    cliargs.check_out_dir(p, a.out)
    if a.report is not None:
        cliargs.check_out_dir(p, a.report, "--report")
    try:
        axes = parse_sweep(a.sweep)
        points = grid(base_point(a), axes)
        validate(a.family, points)
    except PointError as e:
        p.error(str(e))
    spec = CampaignSpec(a.family, a.first, a.count, tuple(points), tuple(k for k, _ in axes))
    out = a.out or Path("out") / "campaign" / (
        f"{a.family}-{a.first}-{a.count}-" + point_hash(a.family, {"spec": json.dumps(spec.as_dict(), sort_keys=True)})[:8])
    path = out / FILENAME
    if path.exists() and not a.resume:
        p.error(f"--out {out}: a campaign is stored there; --resume continues it, or choose another --out")
    if a.resume and not path.exists():
        p.error(f"--resume: no campaign in {out} ({FILENAME} missing)")
    try:
        executor = make_executor(a.jobs, a.scheduler, a.scheduler_timeout)
    except SchedulerError as e:
        p.error(str(e))
    out.mkdir(parents=True, exist_ok=True)
    try:
        store = ResultStore(path, create=True)
    except StoreError as e:
        executor.terminate()
        p.error(str(e))
    stored = store.spec()
    if stored is not None and stored != json.loads(json.dumps(spec.as_dict())):
        executor.terminate()
        store.close()
        p.error(f"--resume: the campaign in {out} was run with other settings: stored {json.dumps(stored)}, "
                f"given {json.dumps(spec.as_dict())}")
    store.set_spec(spec.as_dict())
    done = store.done_keys()
    tasks = spec.tasks(done)
    prog: Progress | None = None

    def on_row(row: dict[str, Any]) -> None:
        store.add(row)
        if prog is not None:
            prog.update(row)
    def on_sigterm(signum: int, frame: Any) -> None:
        raise Terminated()
    main_thread = threading.current_thread() is threading.main_thread()   # signals are the main thread's
    old_term = signal.signal(signal.SIGTERM, on_sigterm) if main_thread else None
    try:   # from here on, Ctrl-C or SIGTERM at any moment keeps what is stored and says how to resume
        print(f"campaign: {spec.total} runs ({len(points)} grid point(s) x {a.count} {a.family} worlds), "
              f"{spec.total - len(tasks)} already stored, {len(tasks)} to run on {executor.describe()} -> {path}",
              flush=True)
        if a.progress != "none" and not a.quiet:   # -q: no progress
            prog = Progress(spec.total, spec.total - len(tasks), a.progress, a.progress_every)
        execute(tasks, executor, on_row)
    except (KeyboardInterrupt, Terminated, Exception) as e:   # Ctrl-C, SIGTERM, or the engine failed
        if main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_IGN)   # a second SIGTERM must not cut the clean-up short
        executor.terminate()
        if prog is not None:
            prog.close()
        n = store.count()
        store.close()
        cmd = " ".join(["python -m hil.campaign", *map(shlex.quote, _without_resume(argv)),
                        *([] if a.out else ["--out", shlex.quote(str(out))]), "--resume"])
        why = ("interrupted" if isinstance(e, KeyboardInterrupt) else "terminated (SIGTERM)" if isinstance(e, Terminated)
               else f"stopped: the engine failed ({type(e).__name__}: {e})")
        log.warning(f"\n{why}: {n} of {spec.total} runs are kept in {path}; resume with:\n  {cmd}")
        return 130 if isinstance(e, KeyboardInterrupt) else 143 if isinstance(e, Terminated) else 1
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, old_term)
    executor.close()
    if prog is not None:
        prog.close()
    reports = summarize(store, spec)
    store.close()
    if len(reports) == 1:
        print(format_report(reports[0][1]))
    else:
        print(sweep_table(reports, list(spec.axes)))
    doc = reports[0][1] if len(reports) == 1 else {"spec": spec.as_dict(), "points": [r for _, r in reports]}
    (out / "campaign.json").write_text(json.dumps(doc, indent=1) + "\n")
    if a.plot_failures:
        from hil.campaign.figures import plot_failure
        for point, rep in reports:
            for seed, outcome in rep["failed_seeds"][:a.plot_failures]:
                plot_failure(out / f"failure_{seed}{'' if len(reports) == 1 else '_' + point_hash(a.family, point)}.png",
                             a.family, seed, point)
    if a.report is not None:
        from hil.campaign.figures import write_report
        html = write_report(a.report, spec, reports, a.report_worst)
        print(f"report: {html}")
    return 0


def _without_resume(argv: list[str]) -> list[str]:
    return [x for x in argv if x != "--resume"]


def summarize(store: ResultStore, spec: CampaignSpec) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """Each grid point's report from the stored rows, in grid order."""
    out = []
    for point in spec.points:
        rows = list(store.rows(point_hash(spec.family, point)))
        out.append((dict(point), point_report(spec, point, rows)))
    return out


def compare_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.campaign compare",
                                description="Compare campaign B against campaign A: outcome rates with 95 % "
                                            "intervals, per feature, and paired on the seeds both ran.")
    p.add_argument("a", type=Path, help="campaign directory (or its results.sqlite)")
    p.add_argument("b", type=Path, help="campaign directory (or its results.sqlite)")
    p.add_argument("--json", type=Path, help="also write the comparison here")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    try:
        with ResultStore(a.a) as sa, ResultStore(a.b) as sb:
            ra, rb = list(sa.rows()), list(sb.rows())
    except StoreError as e:
        p.error(str(e))
    for name, rows in (("A", ra), ("B", rb)):
        if not rows:
            p.error(f"{name}: the campaign has no finished runs")
    c = compare(ra, rb)
    if not c["pairs"]:
        p.error("nothing to compare: no grid point is in both campaigns")
    print(format_compare(c))
    if a.json:
        a.json.write_text(json.dumps(c, indent=1) + "\n")
    return 0
