"""python -m hil.replay: one run replayed in a browser: the robot in its world, V, k1 and switches beside it.

SOURCE is a run directory (``trace.csv``, and ``world.json`` as ``hil.closed_loop`` and ``hil.sil``
write it), a ``bus.log`` alone (the controller's CTRL_STATUS/CTRL_TELEM/CTRL_POSE frames: its own
pose estimate, mode, V = θ̃²/2 and k1; the world only if ``--scenario`` is given), a scenario TOML, or
a generated world ``FAMILY:SEED`` (both run here, in-process, deterministic; only these show the
controller's active obstacle as it perceived it, with its R_cl boundary). The output is one
self-contained HTML file (data and player inline, no network).
"""

from __future__ import annotations

import argparse
import logging
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any, Mapping

from can_db import cliargs
from can_db.files import CutMessage

#: the CONTROLLER_SWITCH | OBSTACLE_SWITCH | PHASE_SWITCH event bits
SWITCH_BITS = 7
MAX_SAMPLES = 6000
#: the largest trace.csv or bus.log a page is made from (about 10 hours at 100 Hz): a larger file is
#: refused at once rather than read for minutes into memory
MAX_INPUT_BYTES = 512 << 20


log = logging.getLogger("lcnav.replay")   #: what the tool says on stderr (-v/-q)


class ReplayError(CutMessage, ValueError):
    """The source cannot be replayed; the message says why."""


def world_doc(scenario, params) -> dict[str, Any]:
    """The world as a replay draws it: obstacles with R_cl = radius + R_r + epsilon, walls, start,
    target, and each mover's definition (radius; a constant velocity or a walk), from which its
    place at any time follows (``plant_sim.world.Mover.at``)."""
    rr, eps = params.robot.robot_radius_m, params.controller.epsilon_m
    movers = []
    for m in scenario.world.movers:
        movers.append({"radius": m.radius, "waypoints": [list(p) for p in m.waypoints], "speed": m.speed,
                       "loop": m.loop} if m.waypoints else {"radius": m.radius, "x": m.x, "y": m.y, "vx": m.vx,
                                                            "vy": m.vy})
    return {"name": scenario.name,
            "obstacles": [[o.x, o.y, o.radius, o.radius + rr + eps] for o in scenario.world.obstacles],
            "walls": [[w.x1, w.y1, w.x2, w.y2] for w in scenario.world.walls],
            "movers": movers, "start": list(scenario.start), "target": list(scenario.target), "robot_radius_m": rr}


def _mover_tracks(movers, times: list[float]) -> list[list[list[float]]]:
    """Each mover's [xs, ys] at ``times`` (from its definition)."""
    return [[[m.at(t)[0] for t in times], [m.at(t)[1] for t in times]] for m in movers]


def _offset_outline(ob, n: int = 20) -> list[list[float]]:
    """The R_cl boundary of a perceived obstacle: a circle, or a shape's hull offset by r_cl."""
    from firmware_py.core.geometry import Circle
    shape = ob.shape
    if isinstance(shape, Circle):
        return [[round(shape.x + ob.r_cl * math.cos(2 * math.pi * i / 36), 3),
                 round(shape.y + ob.r_cl * math.sin(2 * math.pi * i / 36), 3)] for i in range(37)]
    pts = [(vx + ob.r_cl * math.cos(2 * math.pi * i / n), vy + ob.r_cl * math.sin(2 * math.pi * i / n))
           for vx, vy in shape.vertices for i in range(n)]
    hull = _hull(pts)
    return [[round(x, 3), round(y, 3)] for x, y in hull + hull[:1]]


def _hull(pts: list[tuple[float, float]]) -> list[tuple[float, float]]:
    pts = sorted(set(pts))
    if len(pts) < 3:
        return pts
    cross = lambda o, a, b: (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    lo: list[tuple[float, float]] = []
    hi: list[tuple[float, float]] = []
    for p in pts:
        while len(lo) >= 2 and cross(lo[-2], lo[-1], p) <= 0:
            lo.pop()
        lo.append(p)
    for p in reversed(pts):
        while len(hi) >= 2 and cross(hi[-2], hi[-1], p) <= 0:
            hi.pop()
        hi.append(p)
    return lo[:-1] + hi[:-1]


def command_timing(log: Path, db=None, rate_hz: float | None = None) -> dict[str, Any] | None:
    """The controller's command stream as the bus saw it: the gap before each command frame (ms, by
    the frames' receive timestamps: wall time, also in lockstep) on the command ID with the most
    frames (lcnav WHEEL_CMD, ODrive Set_Input_Vel of one axis, AgileX MOTION_COMMAND); None when the
    log has none. At most ``MAX_SAMPLES`` points, each bucket keeping its longest gap. Each gap is
    placed on the run's time (its tick / ``rate_hz``) where the command carries its tick (lcnav's
    WHEEL_CMD), so the panel's cursor follows the others; otherwise on the log's receive time
    (``axis`` says which: a lockstep run's log is shorter than the run)."""
    import can

    from can_db.bases.agilex import AgxMotionCommand
    from can_db.bases.lcnav import WheelCmd
    from can_db.bases.odrive import OdSetInputVel
    from can_db.codec import Codec
    from can_db.frame import FrameError
    codec = Codec(db, strict=False)
    stamps: dict[int, list[float]] = {}
    ticks: dict[int, list[int]] = {}
    names: dict[int, str] = {}
    try:
        for msg in can.LogReader(str(log)):
            try:
                f = codec.decode(msg)
            except FrameError:
                continue
            if isinstance(f, (WheelCmd, OdSetInputVel, AgxMotionCommand)):
                stamps.setdefault(msg.arbitration_id, []).append(msg.timestamp)
                names[msg.arbitration_id] = f.MESSAGE
                if isinstance(f, WheelCmd):
                    ticks.setdefault(msg.arbitration_id, []).append(f.tick)
    except (OSError, ValueError):
        return None
    if not stamps:
        return None
    fid = max(stamps, key=lambda k: len(stamps[k]))
    ts = stamps[fid]
    gap = [round(1e3 * (b - a), 3) for a, b in zip(ts, ts[1:])]
    tk = ticks.get(fid)
    if tk is not None and len(tk) == len(ts) and rate_hz:
        unwrapped, wraps, last = [], 0, -1
        for k in tk:                      # the tick's low 16 bits, unwrapped
            if k < last - 32768:
                wraps += 1
            last = k
            unwrapped.append(wraps * 65536 + k)
        t = [round(k / rate_hz, 5) for k in unwrapped[1:]]
        axis = "the run's time (the command's tick)"
    else:
        t = [round(b - ts[0], 5) for b in ts[1:]]
        axis = "the bus log's receive time (wall clock, s from its first command: not the run's time in lockstep)"
    step = max(1, math.ceil(len(gap) / MAX_SAMPLES))
    if step > 1:
        idx = [max(range(i, min(i + step, len(gap))), key=gap.__getitem__) for i in range(0, len(gap), step)]
        t, gap = [t[i] for i in idx], [gap[i] for i in idx]
    return {"name": f"{names[fid]} 0x{fid:03X}", "frames": len(ts), "t": t, "gap_ms": gap,
            "max_ms": max(gap) if gap else None, "axis": axis}


def _run_db(run_dir: Path):
    """The run's bus as its params.toml describes it (hil.sil writes one), else lcnav's."""
    from can_db.bases import build_database
    from firmware_py.params import ConfigError, load_params
    try:
        return build_database(load_params(run_dir / "params.toml").base)
    except (ConfigError, OSError):
        return None


def from_trace(run_dir: Path) -> dict[str, Any]:
    trace = run_dir / "trace.csv"
    if not trace.exists():
        raise ReplayError(f"{run_dir}: no trace.csv")
    cols: dict[str, list[str]] = {}
    with trace.open(newline="") as f:
        for row in csv.DictReader(f):
            for k, v in row.items():
                cols.setdefault(k, []).append(v)
    if not cols or "t_s" not in cols:
        raise ReplayError(f"{trace}: empty, or not a trace.csv")
    d: dict[str, Any] = {"t": [float(v) for v in cols["t_s"]], "x": [float(v) for v in cols["x_m"]],
                         "y": [float(v) for v in cols["y_m"]], "th": [float(v) for v in cols["theta_rad"]],
                         "mode": cols["mode"], "V": [float(v) for v in cols["V"]], "k1": [float(v) for v in cols["k1"]],
                         "events": [int(v) for v in cols["events"]]}
    if "w_left_rad_s" in cols:
        d["wl"] = [float(v) for v in cols["w_left_rad_s"]]
        d["wr"] = [float(v) for v in cols["w_right_rad_s"]]
    d["mv"] = [[[float(v) for v in cols[f"mover{i}_x_m"]], [float(v) for v in cols[f"mover{i}_y_m"]]]
               for i in range(len(cols)) if f"mover{i}_x_m" in cols and f"mover{i}_y_m" in cols]
    wj, sj = run_dir / "world.json", run_dir / "summary.json"
    d["world"] = json.loads(wj.read_text()) if wj.exists() else None
    s = json.loads(sj.read_text()) if sj.exists() else {}
    log = run_dir / "bus.log"
    d["bus"] = command_timing(log, _run_db(run_dir), s.get("rate_hz")) if log.is_file() else None
    d["title"] = f"{s.get('scenario', run_dir.name)}: {s.get('outcome', '?')} in {s.get('time_s', d['t'][-1]):.2f} s " \
                 f"(trace.csv: plant ground truth)"
    return d


def from_bus_log(log: Path, scenario: Path | None, base: str | None, rate_hz: float = 100.0) -> dict[str, Any]:
    """Time is the controller's tick k times T = 1/rate_hz: a lockstep SIL runs faster than real time,
    so the frames' receive times would compress the run."""
    from can_db.bases import BaseConfig, build_database
    from hil.buslog import read_bus_log
    try:
        db = build_database(BaseConfig(profile=base) if base else BaseConfig())
        bt = read_bus_log(log, db)
    except (OSError, ValueError) as e:
        raise ReplayError(f"{log}: cannot read the bus log ({e})") from None
    if not bt.tick or not bt.pose_tick:
        raise ReplayError(f"{log}: no controller telemetry (CTRL_STATUS/CTRL_TELEM/CTRL_POSE) in the log")
    pose = {k: (x, y, th) for k, x, y, th in zip(bt.pose_tick, bt.x, bt.y, bt.theta)}
    d: dict[str, Any] = {k: [] for k in ("t", "x", "y", "th", "mode", "V", "k1", "events")}
    for i, k in enumerate(bt.tick):
        if k not in pose:
            continue
        x, y, th = pose[k]
        for key, v in (("t", k / rate_hz), ("x", x), ("y", y), ("th", th), ("mode", bt.mode[i]), ("V", bt.V[i]),
                       ("k1", bt.k1[i]), ("events", bt.events[i])):
            d[key].append(v)
    wheels = _wheel_commands(log, db)
    if wheels:
        d["wl"] = [wheels.get(round(t * rate_hz), (None, None))[0] for t in d["t"]]
        d["wr"] = [wheels.get(round(t * rate_hz), (None, None))[1] for t in d["t"]]
    d["bus"] = command_timing(log, db, rate_hz)
    d["world"] = None
    if scenario is not None:
        from hil.loop import controller_params
        from plant_sim import ScenarioError, load_scenario
        try:
            sc = load_scenario(scenario)
        except ScenarioError as e:
            raise ReplayError(str(e)) from None
        d["world"] = world_doc(sc, controller_params(sc))
        d["mv"] = _mover_tracks(sc.world.movers, d["t"])
    gaps = bt.gaps()
    d["title"] = (f"{log.name}: {bt.frames} frames, {len(d['t'])} controller ticks (the controller's own pose "
                  f"estimate, from CTRL_POSE)" + (f"; {sum(b - a + 1 for a, b in gaps)} ticks missing" if gaps else ""))
    return d


def _wheel_commands(log: Path, db) -> dict[int, tuple[float, float]]:
    """lcnav's WHEEL_CMD by the tick it carries (its low 16 bits, unwrapped as CTRL_STATUS's are).
    ODrive's and AgileX's commands carry no tick: their wheel panel is empty."""
    import can

    from can_db.bases.lcnav import WheelCmd
    from can_db.codec import Codec
    from can_db.frame import FrameError
    codec = Codec(db, strict=False)
    out: dict[int, tuple[float, float]] = {}
    wraps, last = 0, -1
    for msg in can.LogReader(str(log)):
        try:
            f = codec.decode(msg)
        except FrameError:
            continue
        if isinstance(f, WheelCmd):
            if f.tick < last - 32768:
                wraps += 1
            last = f.tick
            out[wraps * 65536 + f.tick] = (f.left_rad_s, f.right_rad_s)
    return out


def from_world(source: str, rate_hz: float, gain: str | None) -> dict[str, Any]:
    """Run a scenario file or FAMILY:SEED here and keep, per tick, the active obstacle's R_cl outline."""
    from firmware_py.core.avoidance.obstacles import find
    from hil.loop import controller_params, run_closed_loop
    from hil.worlds import load_source
    from plant_sim import ScenarioError
    try:
        sc = load_source(source)
    except ScenarioError as e:
        raise ReplayError(str(e)) from None
    params = controller_params(sc, {"gain": gain} if gain else None)
    shapes: list[list[list[float]]] = []
    index: dict[str, int] = {}
    active: list[int] = []

    def observe(ctrl) -> None:
        st = ctrl.state
        ob = find(st.obstacles, st.active) if st.mode.name.startswith("AVOIDANCE") else None
        if ob is None:
            active.append(-1)
            return
        outline = _offset_outline(ob)
        key = json.dumps(outline)
        if key not in index:
            index[key] = len(shapes)
            shapes.append(outline)
        active.append(index[key])
    run = run_closed_loop(sc, params, rate_hz, observe=observe)
    rows = run.rows
    n = len(rows)
    active = (active + active[-1:])[:n]     # a collision run's contact row repeats the last record
    d = {"t": [r[0] for r in rows], "x": [r[1] for r in rows], "y": [r[2] for r in rows], "th": [r[3] for r in rows],
         "mode": [r[4] for r in rows], "V": [r[5] for r in rows], "k1": [r[6] for r in rows],
         "events": [r[13] for r in rows], "active": active, "shapes": shapes, "world": world_doc(sc, params),
         "mv": [[[r[17 + 2 * j] for r in rows], [r[18 + 2 * j] for r in rows]] for j in range(len(sc.world.movers))],
         "wl": [r[9] for r in rows], "wr": [r[10] for r in rows], "bus": None}
    d["title"] = f"{sc.name} ({', '.join(sc.tags) or 'scenario'}): {run.outcome} in {run.time_s:.2f} s at " \
                 f"{rate_hz:g} Hz, gain {params.controller.gain}, min clearance {run.min_clearance_m:.3f} m"
    return d


def decimate(d: dict[str, Any], max_samples: int = MAX_SAMPLES) -> dict[str, Any]:
    """At most ``max_samples`` frames, keeping every tick with a switch (the markers stay exact)."""
    n = len(d["t"])
    d["switches"] = [round(d["t"][i], 5) for i in range(n) if d["events"][i] & SWITCH_BITS]
    step = max(1, math.ceil(n / max_samples))
    keep = [i for i in range(n) if i % step == 0 or i == n - 1 or d["events"][i] & SWITCH_BITS]
    out = {k: ([v[i] for i in keep] if isinstance(v, list) and len(v) == n else v) for k, v in d.items()}
    if d.get("mv"):
        out["mv"] = [[[round(xs[i], 4) for i in keep], [round(ys[i], 4) for i in keep]] for xs, ys in d["mv"]]
    for k in ("x", "y", "th", "V", "k1", "t", "wl", "wr"):
        if k in out:
            out[k] = [round(v, 5) if v is not None and math.isfinite(v) else None for v in out[k]]
    return out


def render(d: Mapping[str, Any]) -> str:
    data = json.dumps(d, separators=(",", ":")).replace("</", "<\\/")
    return PAGE.replace("/*DATA*/null", data).replace("{{TITLE}}", _esc(d.get("title", "replay")))


def _esc(s: str) -> str:
    return s.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


PAGE = r"""<!doctype html><html><head><meta charset="utf-8"><title>lcnav replay</title>
<style>body{font-family:sans-serif;margin:12px;color:#222}#wrap{display:flex;gap:12px;flex-wrap:wrap}
canvas{border:1px solid #ccc;background:#fff}#bar{margin:8px 0;display:flex;gap:10px;align-items:center}
#slider{width:520px}#info{font-family:monospace;white-space:pre}
#legend{font-size:12px;max-width:660px;display:flex;flex-wrap:wrap;gap:2px 12px}#legend span{white-space:nowrap}</style></head><body>
<h3>{{TITLE}}</h3>
<div id="bar"><button id="play">pause</button><input id="slider" type="range" min="0" value="0">
<label>speed <select id="speed"><option>0.5</option><option selected>1</option><option>2</option><option>5</option>
<option>10</option></select>x</label><span id="info"></span></div>
<div id="wrap"><div><canvas id="map" width="660" height="660"></canvas><div id="legend"></div></div>
<canvas id="plots" width="560" height="900"></canvas></div>
<script>
const D=/*DATA*/null;
const N=D.t.length, map=document.getElementById('map'), mc=map.getContext('2d');
const pl=document.getElementById('plots'), pc=pl.getContext('2d');
const slider=document.getElementById('slider'); slider.max=N-1;
const W=D.world; let xs=D.x.filter(v=>v!==null), ys=D.y.filter(v=>v!==null);
if(W){for(const o of W.obstacles){xs.push(o[0]-o[3],o[0]+o[3]);ys.push(o[1]-o[3],o[1]+o[3]);}
 for(const w of W.walls){xs.push(w[0],w[2]);ys.push(w[1],w[3]);} xs.push(W.target[0]);ys.push(W.target[1]);}
const x0=Math.min(...xs)-0.3,x1=Math.max(...xs)+0.3,y0=Math.min(...ys)-0.3,y1=Math.max(...ys)+0.3;
const sc=Math.min(600/(x1-x0),600/(y1-y0));
const X=x=>50+(x-x0)*sc, Y=y=>610-(y-y0)*sc;
function niceStep(span){const raw=span/8,p=Math.pow(10,Math.floor(Math.log10(raw)));for(const m of [1,2,5,10])if(m*p>=raw)return m*p;return 10*p;}
function drawAxes(){const st=niceStep(Math.max(x1-x0,y1-y0));mc.font='11px sans-serif';mc.fillStyle='#444';mc.strokeStyle='#eee';mc.lineWidth=1;
 for(let v=Math.ceil(x0/st)*st;v<=x1;v+=st){mc.beginPath();mc.moveTo(X(v),Y(y0));mc.lineTo(X(v),Y(y1));mc.stroke();mc.fillText(+v.toFixed(3)+'',X(v)-8,Y(y0)+14);}
 for(let v=Math.ceil(y0/st)*st;v<=y1;v+=st){mc.beginPath();mc.moveTo(X(x0),Y(v));mc.lineTo(X(x1),Y(v));mc.stroke();mc.fillText(+v.toFixed(3)+'',X(x0)-40,Y(v)+4);}
 mc.strokeStyle='#999';mc.strokeRect(X(x0),Y(y1),(x1-x0)*sc,(y1-y0)*sc);mc.fillStyle='#222';mc.fillText('x [m]',X(x1)-30,Y(y0)+30);
 mc.save();mc.translate(12,Y(y1)+40);mc.rotate(-Math.PI/2);mc.fillText('y [m]',-20,0);mc.restore();
 const bar=st;mc.lineWidth=3;mc.strokeStyle='#000';mc.beginPath();mc.moveTo(X(x0)+10,Y(y0)+28);mc.lineTo(X(x0)+10+bar*sc,Y(y0)+28);mc.stroke();
 mc.lineWidth=1;mc.fillText(bar+' m',X(x0)+16+bar*sc,Y(y0)+32);}
const MODECOL={ATTRACTION:'#1f77b4',AVOIDANCE_ATTRACTIVE:'#2ca02c',AVOIDANCE_REPULSIVE:'#d62728',EVADE:'#ff7f0e',GOAL_REACHED:'#9467bd',SAFE_STOP:'#000',IDLE:'#888'};
function circle(ctx,x,y,r,fill,stroke,dash){ctx.beginPath();ctx.arc(X(x),Y(y),r*sc,0,2*Math.PI);
 if(fill){ctx.fillStyle=fill;ctx.fill();} if(stroke){ctx.setLineDash(dash||[]);ctx.strokeStyle=stroke;ctx.stroke();ctx.setLineDash([]);}}
function drawMap(i){mc.clearRect(0,0,660,660);drawAxes();mc.lineWidth=1;
 if(W){for(const o of W.obstacles){circle(mc,o[0],o[1],o[2],'#555');circle(mc,o[0],o[1],o[3],null,'#999',[5,4]);}
  mc.lineWidth=3;mc.strokeStyle='#000';for(const w of W.walls){mc.beginPath();mc.moveTo(X(w[0]),Y(w[1]));mc.lineTo(X(w[2]),Y(w[3]));mc.stroke();}
  mc.lineWidth=1;circle(mc,W.target[0],W.target[1],W.target[2],'rgba(44,160,44,0.6)');
  circle(mc,W.start[0],W.start[1],0.04,'#000');}
 if(D.mv&&W&&W.movers){D.mv.forEach((m,j)=>{const r=W.movers[j]?W.movers[j].radius:0.25;mc.lineWidth=1;
  mc.strokeStyle='rgba(148,103,189,0.45)';mc.beginPath();const j0=Math.max(0,i-Math.round(3/Math.max(1e-3,(D.t[1]-D.t[0])||0.01)));
  for(let q=j0;q<=i;q++){if(q===j0)mc.moveTo(X(m[0][q]),Y(m[1][q]));else mc.lineTo(X(m[0][q]),Y(m[1][q]));}mc.stroke();
  circle(mc,m[0][i],m[1][i],r,'rgba(148,103,189,0.55)','#6a3d9a');});}
 if(D.active&&D.active[i]>=0){const s=D.shapes[D.active[i]];mc.beginPath();
  s.forEach((p,j)=>j?mc.lineTo(X(p[0]),Y(p[1])):mc.moveTo(X(p[0]),Y(p[1])));mc.lineWidth=2.5;mc.strokeStyle='#ff7f0e';mc.stroke();mc.lineWidth=1;}
 mc.lineWidth=1.6;for(let j=1;j<=i;j++){if(D.x[j]===null||D.x[j-1]===null)continue;mc.beginPath();
  mc.strokeStyle=MODECOL[D.mode[j]]||'#1f77b4';mc.moveTo(X(D.x[j-1]),Y(D.y[j-1]));mc.lineTo(X(D.x[j]),Y(D.y[j]));mc.stroke();}
 mc.lineWidth=1;const rr=W?W.robot_radius_m:0.2;
 if(D.x[i]!==null){circle(mc,D.x[i],D.y[i],rr,'rgba(31,119,180,0.25)','#1f77b4');mc.beginPath();
  mc.moveTo(X(D.x[i]),Y(D.y[i]));mc.lineTo(X(D.x[i]+rr*Math.cos(D.th[i])),Y(D.y[i]+rr*Math.sin(D.th[i])));mc.strokeStyle='#000';mc.stroke();}
 }
(function(){const lg=document.getElementById('legend');let h='path by mode: ';
 for(const [m,c] of Object.entries(MODECOL))h+='<span style="color:'+c+'">&#9632; '+m.toLowerCase()+'</span>';
 if(D.active)h+='<span style="color:#ff7f0e">&#9632; active obstacle: R_cl boundary as perceived</span>';
 h+='<span>grey dashed: R_cl of the true obstacles</span>';
 if(D.mv&&D.mv.length)h+='<span style="color:#6a3d9a">&#9679; movers where they were, with their last 3 s</span>';
 if(!W)h+='<br><b style="color:#a00">world unknown (a bus log without --scenario): the path only, no obstacles or walls</b>';
 lg.innerHTML=h;})();
const T0=D.t[0],T1=D.t[N-1];
// one panel: several series [values, colour] over times ts (default D.t), a shared y range
function series(ctx,top,h,list,label,log,ts,switches,runAxis){ts=ts||D.t;const tl=ts.length?ts[0]:0,th=ts.length?ts[ts.length-1]:1;
 const own=ts===D.t||runAxis,a0=own?T0:tl,a1=own?T1:th,PX=t=>50+(t-a0)/((a1-a0)||1)*495;
 ctx.strokeStyle='#ccc';ctx.strokeRect(50,top,495,h);ctx.fillStyle='#222';ctx.font='12px sans-serif';ctx.fillText(label,52,top-4);
 const vs=list.map(([vals,c])=>(vals||[]).map(a=>a===null?null:(log?Math.log10(Math.max(a,1e-6)):a)));
 const f=[].concat(...vs).filter(a=>a!==null);
 if(!f.length){ctx.fillStyle='#a00';ctx.fillText('no data in this source',60,top+h/2);return PX;}
 let lo=Math.min(...f),hi=Math.max(...f);if(hi-lo<1e-9){hi=lo+1;}const PY=a=>top+h-(a-lo)/(hi-lo)*h;
 ctx.fillText((log?'1e'+hi.toFixed(1):hi.toPrecision(3)),2,top+10);ctx.fillText((log?'1e'+lo.toFixed(1):lo.toPrecision(3)),2,top+h);
 if(!log&&lo<0&&hi>0){ctx.strokeStyle='#ddd';ctx.beginPath();ctx.moveTo(50,PY(0));ctx.lineTo(545,PY(0));ctx.stroke();}
 if(switches){ctx.strokeStyle='rgba(214,39,40,0.35)';for(const s of D.switches){ctx.beginPath();ctx.moveTo(PX(s),top);ctx.lineTo(PX(s),top+h);ctx.stroke();}}
 vs.forEach((v,k)=>{ctx.strokeStyle=list[k][1];ctx.beginPath();let pen=false;for(let j=0;j<v.length;j++){if(v[j]===null){pen=false;continue;}
  if(pen)ctx.lineTo(PX(ts[j]),PY(v[j]));else ctx.moveTo(PX(ts[j]),PY(v[j]));pen=true;}ctx.stroke();});
 ctx.fillStyle='#222';ctx.fillText(a0.toFixed(2)+' s',50,top+h+13);ctx.fillText(a1.toFixed(2)+' s',505,top+h+13);return PX;}
const bg=document.createElement('canvas');bg.width=560;bg.height=900;const bc=bg.getContext('2d');
const PX=series(bc,30,170,[[D.V,'#1f77b4']],'V = theta_tilde^2/2 (log), switches in red',true,null,true);
series(bc,250,170,[[D.k1,'#d62728']],'k1 [1/s]',false,null,true);
series(bc,470,170,[[D.wl,'#1f77b4'],[D.wr,'#ff7f0e']],'wheel commands [rad/s]: left (blue), right (orange)'+(D.wl?'':' (not in this source)'),false,null,true);
const B=D.bus;
series(bc,700,170,B?[[B.gap_ms,'#555']]:[],B?('bus: gap before each '+B.name+' [ms] ('+B.frames+' frames, longest '+B.max_ms+' ms), at '+(B.axis||'receive time')):'bus: none (an in-process run has no bus)',false,B?B.t:[],false,!!(B&&B.axis&&B.axis.indexOf("run's time")>=0));
function drawPlots(i){pc.clearRect(0,0,560,900);pc.drawImage(bg,0,0);const x=PX(D.t[i]);pc.strokeStyle='#000';pc.beginPath();pc.moveTo(x,20);pc.lineTo(x,(B&&B.axis&&B.axis.indexOf("run's time")>=0)?870:640);pc.stroke();}
const info=document.getElementById('info');let i=0,playing=true,last=null;
function show(j){i=j;slider.value=j;drawMap(j);drawPlots(j);
 info.textContent='t '+D.t[j].toFixed(2)+' s  '+D.mode[j]+'  V '+(D.V[j]===null?'-':D.V[j].toExponential(2))+'  k1 '+(D.k1[j]===null?'-':D.k1[j].toFixed(2));}
slider.oninput=()=>{show(+slider.value);};
document.getElementById('play').onclick=e=>{playing=!playing;e.target.textContent=playing?'pause':'play';last=null;if(playing&&i>=N-1)show(0);};
function frame(ts){if(playing){if(last!==null){const sp=+document.getElementById('speed').value;let t=D.t[i]+(ts-last)/1000*sp;
 let j=i;while(j<N-1&&D.t[j+1]<=t)j++;if(j!==i)show(j);if(j>=N-1){playing=false;document.getElementById('play').textContent='play';}}last=ts;}
 requestAnimationFrame(frame);}
const q=new URLSearchParams(location.search);if(q.has('t')){let t=+q.get('t'),j=0;while(j<N-1&&D.t[j+1]<=t)j++;playing=false;show(j);}else show(0);
requestAnimationFrame(frame);
</script></body></html>
"""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hil.replay", description=__doc__.splitlines()[0],
                                epilog="Open the HTML in a browser; ?t=SECONDS in its URL opens it paused at that time.")
    p.add_argument("source", help="RUN_DIR (trace.csv), a bus.log, a scenario .toml, or FAMILY:SEED (e.g. hard:17)")
    p.add_argument("--out", type=Path, required=True, help="the HTML file to write")
    p.add_argument("--scenario", type=Path, help="with a bus.log: the scenario, to draw its world")
    p.add_argument("--base", help="with a bus.log: the base profile its frames use (default lcnav)")
    p.add_argument("--rate", type=cliargs.rate_hz, default=100.0, metavar="HZ", help="for a world run here, and a bus.log's tick period (default 100)")
    p.add_argument("--gain", choices=("constant", "paper", "discrete"), help="for a world run here")
    cliargs.add_verbosity(p)
    a = p.parse_args(argv)
    cliargs.setup_logging(a)
    if a.out.exists() and a.out.is_dir():
        p.error(f"--out: {a.out} is a directory; give the HTML file's name")
    cliargs.check_out_dir(p, a.out.parent if str(a.out.parent) else Path("."))
    src = Path(a.source)
    big = src / "trace.csv" if src.is_dir() else src
    try:
        size = big.stat().st_size if big.is_file() else 0
    except OSError:
        size = 0
    if size > MAX_INPUT_BYTES:
        log.error(f"error: {big}: {size / (1 << 20):.0f} MiB, over the replay's limit of {MAX_INPUT_BYTES >> 20} MiB "
                  f"(about 10 hours at 100 Hz); replay a part of it (e.g. head -n 2000000 {big.name} > part)")
        return cliargs.EXIT_BAD_INPUT
    try:
        if src.is_dir():
            d = from_trace(src)
        elif src.is_file() and src.suffix != ".toml":
            d = from_bus_log(src, a.scenario, a.base, a.rate)
        else:
            d = from_world(a.source, a.rate, a.gain)
    except ReplayError as e:
        log.error(f"error: {e}")
        return 2
    if not d["t"]:
        log.error(f"error: {a.source}: nothing to replay (no ticks)")
        return 2
    page = render(decimate(d))
    try:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(page, encoding="utf-8")
    except OSError as e:
        log.error(f"error: cannot write {a.out}: {e.strerror or e}")
        return cliargs.EXIT_OUTPUT
    print(f"replay: {len(d['t'])} ticks -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
