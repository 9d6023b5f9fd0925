"""Campaign statistics: one point's report, a sweep's table, and the comparison of two campaigns.

Rates carry Wilson 95 % score intervals (exact enough at 0 % and 100 %, where the normal
approximation gives a zero-width interval); a difference between two campaigns carries Newcombe's
hybrid interval, and with the same seeds on both sides the runs are also paired (seeds that changed
outcome each way, McNemar's exact test), which sees much smaller effects than the rates alone.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any, Mapping

Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval for k successes in n trials (0..1); (nan, nan) for n = 0. It always holds
    k / n: at k = n (or 0) the formula's bound is 1 (or 0) only up to rounding (wilson(n, n)[1] was
    1 - 1e-16 for 164 of the n up to 399, and a report's error bar went negative)."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    lo, hi = max(0.0, c - h), min(1.0, c + h)
    if k == 0:
        lo = 0.0
    if k == n:
        hi = 1.0
    return min(lo, p), max(hi, p)


def newcombe(k1: int, n1: int, k2: int, n2: int) -> tuple[float, float]:
    """95 % interval of p2 - p1 (Newcombe's method 10, from the two Wilson intervals)."""
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = wilson(k1, n1)
    l2, u2 = wilson(k2, n2)
    d = p2 - p1
    return d - math.sqrt((p2 - l2) ** 2 + (u1 - p1) ** 2), d + math.sqrt((u2 - p2) ** 2 + (p1 - l1) ** 2)


def mcnemar_p(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for b and c discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def report(results: list[dict[str, Any]], first: int, count: int, overrides: dict[str, Any] | None,
           rate_hz: float, family: str) -> dict[str, Any]:
    """The campaign's statistics from its runs' summaries (also from a campaign.json's results)."""
    outcomes = Counter(r["outcome"] for r in results)
    t_min = next((r["t_min_s"] for r in results if r["outcome"] != "error"), math.nan)
    period = 1.0 / rate_hz
    # a switch the run ended (time limit) less than t_min + T after, unrecovered: not measurable
    switches, unmeasured = [], 0
    for r in results:
        for sw in r["switches"]:
            if sw["recovered_in_s"] is None and sw["t_s"] + t_min + period > r["time_s"] + 1e-9:
                unmeasured += 1
            else:
                switches.append(sw)
    # Switches whose V jumped above its target, were never cut by saturation, kept their set-point
    # and ran their course: the ones eq. 12 promises a recovery within t_min for.
    jumps = [sw for sw in switches if sw["recovered_in_s"] != 0.0]
    unsat = [sw for sw in jumps if not sw["saturated"] and not sw["superseded"] and not sw.get("setpoint_moved")]
    by_tag: dict[str, Counter] = {}
    fail_by_tag: dict[str, Counter] = {}
    for r in results:
        for tag in r["tags"]:
            by_tag.setdefault(tag, Counter())[r["outcome"]] += 1
            if r.get("failure"):
                fail_by_tag.setdefault(tag, Counter())[r["failure"]] += 1
    from hil.failures import CLASSES, STALL_S
    failures = {c: [r["seed"] for r in results if r.get("failure") == c] for c in CLASSES}
    stalled = sorted(((r.get("still_unexplained_s") or 0.0, r["seed"], r["outcome"]) for r in results
                      if (r.get("still_unexplained_s") or 0.0) > STALL_S), reverse=True)
    return {
        "count": count,
        "family": family,
        "by_feature": {k: dict(v) for k, v in sorted(by_tag.items())},
        "first_seed": first,
        "overrides": overrides or {},
        "outcomes": dict(outcomes),
        "reached_ratio": outcomes["reached"] / count if count else math.nan,
        "reached_ci95": wilson(outcomes["reached"], len(results)),
        "collisions": outcomes["collision"],
        "errors": outcomes["error"],
        "error_messages": sorted({r["error"] for r in results if r["outcome"] == "error"})[:10],
        "min_clearance_m": min(r["min_clearance_m"] for r in results),
        "mean_time_s": sum(r["time_s"] for r in results if r["outcome"] == "reached") / max(1, outcomes["reached"]),
        "switches": len(switches),
        "switches_unmeasured": unmeasured,
        "switches_saturated": sum(1 for sw in switches if sw["saturated"]),
        "jumps": len(jumps),
        "jumps_superseded": sum(1 for sw in jumps if sw["superseded"]),
        "jumps_setpoint_moved": sum(1 for sw in jumps if sw.get("setpoint_moved") and not sw["superseded"]),
        "unsaturated_jumps": len(unsat),
        "unsaturated_jumps_recovered_within_t_min": sum(
            1 for sw in unsat if sw["recovered_in_s"] is not None and sw["recovered_in_s"] <= t_min + period + 1e-9),
        "worst_recovery_s": max((sw["recovered_in_s"] for sw in unsat if sw["recovered_in_s"] is not None), default=None),
        "t_min_s": t_min,
        "work_units": _work(results),
        "movers": _movers(results),
        "failed_seeds": [(r["seed"], r["outcome"]) for r in results if r["outcome"] != "reached"],
        #: what kept the timeouts from the target (hil.failures), the seeds of each class, per feature
        "failures": failures,
        "failures_by_feature": {k: dict(v) for k, v in sorted(fail_by_tag.items())},
        #: runs still for more than STALL_S with a goal and no cause (reached or not): (s, seed, outcome)
        "stalls": [(round(t, 3), seed, o) for t, seed, o in stalled],
        #: the controller's own causes of those runs' still time (s, hil.failures.liveness)
        "stall_causes": _stall_causes(results, {seed for _, seed, _ in stalled}),
        "results": results,
    }


def _stall_causes(results: list[dict[str, Any]], seeds: set[int]) -> dict[str, float]:
    """Seconds still (1 s or more into a still time) by the controller's cause, over the stalled runs."""
    out: dict[str, float] = {}
    for r in results:
        live = r.get("liveness")
        if r["seed"] in seeds and live:
            for k, v in live["held_s"].items():
                out[k] = out.get(k, 0.0) + v
    return {k: round(v, 3) for k, v in sorted(out.items(), key=lambda kv: -kv[1])}


#: the mover speeds (m/s) the closest approaches are binned by
SPEED_BINS = (0.3, 0.5, 1.0, 1.5)


def _movers(results: list[dict[str, Any]]) -> dict[str, Any] | None:
    """What the people did to the runs (None when no run had a mover): contacts by cause (the robot
    moving, or at rest: the mover's doing; with a mover or a static surface), the worlds without any
    contact (all, and those whose every mover is at most 0.3 m/s: slower than the robot), the time
    the supervisor held the robot, the times it was cornered, and the closest approach per mover
    speed (m, the gap between the discs)."""
    with_movers = [r for r in results if r.get("mover_gaps")]
    if not with_movers:
        return None
    contacts = Counter()
    for r in with_movers:
        c = r.get("collision")
        if r["outcome"] == "collision" and c:
            contacts[("mover" if c.get("mover") is not None else "static") + "_" +
                     ("robot_at_rest" if c.get("robot_at_rest") else "robot_moving")] += 1
    slow = [r for r in with_movers if all(g["speed_m_s"] <= 0.3 for g in r["mover_gaps"])]
    held = [r["movers"]["held_s"] for r in with_movers if r.get("movers")]
    bins: dict[str, list[float]] = {}
    for r in with_movers:
        for g in r["mover_gaps"]:
            if g.get("closest_gap_m") is None:
                continue
            lab = next((f"<= {b:g}" for b in SPEED_BINS if g["speed_m_s"] <= b + 1e-9), f"> {SPEED_BINS[-1]:g}")
            bins.setdefault(lab, []).append(g["closest_gap_m"])
    def q(v: list[float], f: float) -> float:
        v = sorted(v)
        return round(v[min(len(v) - 1, int(f * len(v)))], 4)
    return {
        "worlds": len(with_movers),
        "contacts": dict(contacts),
        "contacts_robot_moving": contacts["mover_robot_moving"] + contacts["static_robot_moving"],
        "worlds_without_contact": sum(1 for r in with_movers if r["outcome"] != "collision"),
        "slow_worlds": len(slow),
        "slow_worlds_without_contact": sum(1 for r in slow if r["outcome"] != "collision"),
        "slow_worlds_reached": sum(1 for r in slow if r["outcome"] == "reached"),
        "held_s_mean": round(sum(held) / len(held), 3) if held else 0.0,
        "held_s_max": round(max(held), 3) if held else 0.0,
        "cornered_events": sum(r["movers"]["cornered_events"] for r in with_movers if r.get("movers")),
        "closest_gap_m_by_speed": {k: {"movers": len(v), "min": round(min(v), 4), "p10": q(v, 0.1),
                                       "median": q(v, 0.5)} for k, v in sorted(bins.items())},
    }


def _work(results: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The steps' work units over the campaign: the worlds' worst tick and p99 (their median and the
    worst world), so a world whose tick would not fit a period shows without a clock."""
    w = [(r["work_units"]["max"], r["work_units"]["p99"], r["seed"]) for r in results if r.get("work_units")]
    if not w:
        return None
    worst = max(w)
    p99s = sorted(x[1] for x in w)
    maxes = sorted(x[0] for x in w)
    return {"worst_tick": worst[0], "worst_seed": worst[2], "worst_p99": max(p99s),
            "median_world_p99": p99s[len(p99s) // 2], "median_world_max": maxes[len(maxes) // 2]}


def format_report(rep: dict[str, Any]) -> str:
    o = rep["outcomes"]
    lines = [
        f"campaign: {rep['count']} {rep.get('family', 'easy')} worlds from seed {rep['first_seed']}, "
        f"overrides {rep['overrides'] or 'none'}",
        f"  reached {o.get('reached', 0)} ({100 * rep['reached_ratio']:.1f} %, 95 % CI "
        f"{_pct(rep.get('reached_ci95', (math.nan, math.nan)))}), collisions {o.get('collision', 0)}, "
        f"timeouts {o.get('timeout', 0)}" + (f", ERRORS {o['error']} (runs that raised: {rep['error_messages']})"
                                           if o.get("error") else ""),
        f"  min clearance {rep['min_clearance_m']:.3f} m, mean time to target {rep['mean_time_s']:.1f} s",
        f"  switches {rep['switches']} (saturated {rep['switches_saturated']}; "
        f"{rep.get('switches_unmeasured', 0)} more too near the run's end to measure); V jumps {rep['jumps']}, of which "
        f"superseded {rep['jumps_superseded']}, set-point moved {rep['jumps_setpoint_moved']}",
        f"  unsaturated, not superseded, set-point-stable jumps {rep['unsaturated_jumps']}: recovered within "
        f"t_min + T {rep['unsaturated_jumps_recovered_within_t_min']} (worst {rep['worst_recovery_s']} s, "
        f"t_min {rep['t_min_s']:.3f} s)",
    ]
    w = rep.get("work_units")
    if w:
        lines.append(f"  work units per tick: worst {w['worst_tick']} (seed {w['worst_seed']}), worst world's p99 "
                     f"{w['worst_p99']}, median world's p99 {w['median_world_p99']} and worst {w['median_world_max']}")
    m = rep.get("movers")
    if m:
        lines.append(f"  movers: {m['worlds']} worlds with people; contacts {m['contacts'] or 'none'} (with the robot "
                     f"moving: {m['contacts_robot_moving']}); without any contact {m['worlds_without_contact']}; "
                     f"slow worlds (every mover <= 0.3 m/s) {m['slow_worlds']}: {m['slow_worlds_without_contact']} "
                     f"without contact, {m['slow_worlds_reached']} reached")
        lines.append(f"  held by the supervisor: mean {m['held_s_mean']} s a run, most {m['held_s_max']} s; cornered "
                     f"{m['cornered_events']} times")
        for k, b in m["closest_gap_m_by_speed"].items():
            lines.append(f"  closest approach, movers {k} m/s: {b['movers']} movers, least {b['min']} m, 10 % under "
                         f"{b['p10']} m, median {b['median']} m")
    fails = rep.get("failures")
    if fails is not None and any(fails.values()):
        lines.append("  timeouts by class (from the trace, hil.failures): "
                     + "; ".join(f"{c} {len(seeds)}" + (f" {seeds[:12]}" if seeds else "") for c, seeds in fails.items()))
    if rep.get("stalls") is not None:
        st = rep["stalls"]
        lines.append(f"  still > 5 s with a goal and no cause (yield, fault): {len(st)} runs"
                     + (f" ({sum(1 for x in st if x[2] == 'reached')} reached), longest {st[0][0]} s (seed {st[0][1]})"
                        if st else ""))
        causes = rep.get("stall_causes")
        if st and causes:
            lines.append("    the controller's cause of their still time (CTRL_PROGRESS Hold): "
                         + ", ".join(f"{k} {v:.1f} s" for k, v in causes.items()))
    if rep.get("family") in ("hard", "box", "crowd"):
        fbf = rep.get("failures_by_feature") or {}
        for tag, c in rep["by_feature"].items():
            n = sum(c.values())
            f = fbf.get(tag) or {}
            lines.append(f"  {tag:12s} {n:5d} worlds: reached {c.get('reached', 0)} ({100 * c.get('reached', 0) / n:.1f} %), "
                         f"collisions {c.get('collision', 0)}, timeouts {c.get('timeout', 0)}"
                         + (" (" + ", ".join(f"{k} {v}" for k, v in sorted(f.items())) + ")" if f else ""))
    if rep["failed_seeds"]:
        lines.append(f"  failed seeds: {rep['failed_seeds']}")
    return "\n".join(lines)


def _pct(ci: tuple[float, float]) -> str:
    return f"{100 * ci[0]:.1f}-{100 * ci[1]:.1f} %"


OUTCOMES = ("reached", "collision", "timeout", "error")


def sweep_table(reports: list[tuple[Mapping[str, Any], dict[str, Any]]], keys: list[str]) -> str:
    """One line per grid point: its reached rate (with CI), collisions, timeouts and the guarantee."""
    head = [*keys, "runs", "reached %", "95 % CI", "coll.", "timeouts", "errors", "min clear. m", "recovered/jumps",
            "worst rec. s"]
    rows = []
    for point, rep in reports:
        o = rep["outcomes"]
        rows.append([*(str(point.get(k)) for k in keys), str(rep["count"]), f"{100 * rep['reached_ratio']:.1f}",
                     _pct(rep["reached_ci95"]), str(o.get("collision", 0)), str(o.get("timeout", 0)),
                     str(o.get("error", 0)),
                     f"{rep['min_clearance_m']:.3f}",
                     f"{rep['unsaturated_jumps_recovered_within_t_min']}/{rep['unsaturated_jumps']}",
                     "-" if rep["worst_recovery_s"] is None else f"{rep['worst_recovery_s']:.3f}"])
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    line = lambda r: "| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |"
    return "\n".join([line(head), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *map(line, rows)])


def _by_point(rows: list[dict[str, Any]]) -> dict[str, tuple[dict[str, Any], list[dict[str, Any]]]]:
    out: dict[str, tuple[dict[str, Any], list[dict[str, Any]]]] = {}
    for r in rows:
        key = f"{r['family']} " + " ".join(f"{k}={v}" for k, v in sorted(r["point"].items()))
        out.setdefault(key, (r["point"], []))[1].append(r)
    return out


def compare(rows_a: list[dict[str, Any]], rows_b: list[dict[str, Any]]) -> dict[str, Any]:
    """B against A: per matching point (or the one point of each), outcome rates and differences
    with 95 % intervals, per-feature reached rates, and the paired view on the seeds both ran."""
    pa, pb = _by_point(rows_a), _by_point(rows_b)
    pairs = [(k, k) for k in pa if k in pb]
    if not pairs and len(pa) == 1 and len(pb) == 1:
        pairs = [(next(iter(pa)), next(iter(pb)))]
    out = {"pairs": [], "only_a": sorted(set(pa) - {a for a, _ in pairs}),
           "only_b": sorted(set(pb) - {b for _, b in pairs})}
    for ka, kb in pairs:
        ra, rb = pa[ka][1], pb[kb][1]
        na, nb = len(ra), len(rb)
        ca, cb = Counter(r["outcome"] for r in ra), Counter(r["outcome"] for r in rb)
        rates = {}
        for o in OUTCOMES:
            rates[o] = {"a": ca[o] / na, "a_ci95": wilson(ca[o], na), "b": cb[o] / nb, "b_ci95": wilson(cb[o], nb),
                        "diff": cb[o] / nb - ca[o] / na, "diff_ci95": newcombe(ca[o], na, cb[o], nb)}
        feats: dict[str, dict[str, Any]] = {}
        tags = sorted({t for r in ra + rb for t in r["tags"]})
        for t in tags:
            fa = [r for r in ra if t in r["tags"]]
            fb = [r for r in rb if t in r["tags"]]
            if not fa or not fb:
                continue
            ka_, kb_ = sum(r["outcome"] == "reached" for r in fa), sum(r["outcome"] == "reached" for r in fb)
            feats[t] = {"n_a": len(fa), "n_b": len(fb), "a": ka_ / len(fa), "b": kb_ / len(fb),
                        "diff_ci95": newcombe(ka_, len(fa), kb_, len(fb))}
        sa, sb = {r["seed"]: r for r in ra}, {r["seed"]: r for r in rb}
        common = sorted(set(sa) & set(sb))
        lost = [s for s in common if sa[s]["outcome"] == "reached" and sb[s]["outcome"] != "reached"]
        gained = [s for s in common if sa[s]["outcome"] != "reached" and sb[s]["outcome"] == "reached"]
        both = [s for s in common if sa[s]["outcome"] == sb[s]["outcome"] == "reached"]
        out["pairs"].append({
            "a": ka, "b": kb, "n_a": na, "n_b": nb, "rates": rates, "by_feature": feats,
            "paired_seeds": len(common), "lost": lost, "gained": gained, "mcnemar_p": mcnemar_p(len(lost), len(gained)),
            "min_clearance_m": (min(r["min_clearance_m"] for r in ra), min(r["min_clearance_m"] for r in rb)),
            "mean_time_both_reached_s": (sum(sa[s]["time_s"] for s in both) / len(both) if both else None,
                                         sum(sb[s]["time_s"] for s in both) / len(both) if both else None),
        })
    return out


def format_compare(c: dict[str, Any]) -> str:
    lines = []
    for p in c["pairs"]:
        lines.append(f"A: {p['a']} ({p['n_a']} runs)\nB: {p['b']} ({p['n_b']} runs)")
        for o, r in p["rates"].items():
            lo, hi = r["diff_ci95"]
            sig = "" if lo <= 0.0 <= hi else "  (differs)"
            lines.append(f"  {o:9s} A {100 * r['a']:5.1f} % [{_pct(r['a_ci95'])}]  B {100 * r['b']:5.1f} % "
                         f"[{_pct(r['b_ci95'])}]  B-A {100 * r['diff']:+5.1f} points [{100 * lo:+.1f}, {100 * hi:+.1f}]{sig}")
        if p["paired_seeds"]:
            lines.append(f"  paired on {p['paired_seeds']} seeds: reached in A only {len(p['lost'])}, in B only "
                         f"{len(p['gained'])} (McNemar exact p = {p['mcnemar_p']:.3g})")
            if p["lost"]:
                lines.append(f"    reached in A only: {p['lost'][:20]}{' ...' if len(p['lost']) > 20 else ''}")
            if p["gained"]:
                lines.append(f"    reached in B only: {p['gained'][:20]}{' ...' if len(p['gained']) > 20 else ''}")
            ta, tb = p["mean_time_both_reached_s"]
            if ta is not None:
                lines.append(f"  mean time where both reached: A {ta:.2f} s, B {tb:.2f} s")
        lines.append(f"  min clearance: A {p['min_clearance_m'][0]:.3f} m, B {p['min_clearance_m'][1]:.3f} m")
        for t, f in p["by_feature"].items():
            lo, hi = f["diff_ci95"]
            lines.append(f"  {t:12s} reached A {100 * f['a']:5.1f} % of {f['n_a']:5d}  B {100 * f['b']:5.1f} % of "
                         f"{f['n_b']:5d}  B-A [{100 * lo:+.1f}, {100 * hi:+.1f}] points")
    for k in c["only_a"]:
        lines.append(f"only in A: {k}")
    for k in c["only_b"]:
        lines.append(f"only in B: {k}")
    return "\n".join(lines)
