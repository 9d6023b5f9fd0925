"""The in-process closed loop on shipped scenarios: outcomes, outputs, determinism."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from firmware_py import Mode
from hil.loop import controller_params, run_closed_loop, trace_csv
from plant_sim import load_scenario

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "hil" / "scenarios" / "paper.toml"


@pytest.mark.parametrize("perception", ["ranges", "oracle"])
@pytest.mark.parametrize("gain", ["constant", "paper", "discrete"])
def test_paper_scenario_reaches_the_target_without_collision(perception, gain):
    sc = load_scenario(PAPER)
    run = run_closed_loop(sc, controller_params(sc, {"perception": perception, "gain": gain}))
    s = run.summary()
    assert s["outcome"] == "reached"
    assert s["min_clearance_m"] > 0.05
    assert s["final_distance_m"] <= sc.target[2] + 0.02
    kinds = {sw["kind"] for sw in s["switches"]}
    assert "phase" in kinds and ("controller" in kinds or "obstacle" in kinds)
    modes = {t.mode for t in run.telemetry}
    assert {Mode.AVOIDANCE_ATTRACTIVE, Mode.AVOIDANCE_REPULSIVE, Mode.ATTRACTION, Mode.GOAL_REACHED} <= modes


def test_paper_velocity_law_stalls_short_of_the_target():
    sc = load_scenario(PAPER)
    run = run_closed_loop(sc, controller_params(sc, {"velocity_law": "paper"}), time_limit_s=60.0)
    assert run.outcome == "timeout"
    assert run.summary()["final_distance_m"] < 0.5   # it got close, then crawled


def test_cli_writes_summary_trace_and_plots(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil.closed_loop", str(PAPER), "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["outcome"] == "reached"
    for key in ("time_s", "min_clearance_m", "path_length_m", "switches"):
        assert key in s
    for sw in s["switches"]:
        assert set(sw) >= {"t_s", "kind", "V_bs", "V_s", "k1", "recovered_in_s", "saturated"}
    rows = list(csv.DictReader((tmp_path / "trace.csv").open()))
    assert rows and {"t_s", "x_m", "y_m", "theta_rad", "mode", "V", "k1", "v_m_s", "omega_rad_s",
                     "w_left_rad_s", "w_right_rad_s"} <= set(rows[0])
    assert rows[-1]["mode"] == "GOAL_REACHED"
    assert (tmp_path / "trajectory.png").stat().st_size > 1000
    assert (tmp_path / "lyapunov.png").stat().st_size > 1000


def test_two_runs_give_byte_identical_traces(tmp_path):
    outs = []
    for i in range(2):
        d = tmp_path / str(i)
        r = subprocess.run([sys.executable, "-m", "hil.closed_loop", str(PAPER), "--out", str(d), "--no-plots"],
                           capture_output=True, text=True, cwd=ROOT)
        assert r.returncode == 0, r.stderr
        outs.append((d / "trace.csv").read_bytes())
    assert outs[0] == outs[1]
    sc = load_scenario(PAPER)
    assert trace_csv(run_closed_loop(sc, controller_params(sc)).rows).encode() == outs[0]


def test_encoder_wrap_during_a_run(tmp_path):
    text = PAPER.read_text() + "\n[robot]\nencoder_offset_ticks = 4294960000\n"
    f = tmp_path / "wrap.toml"
    f.write_text(text)
    sc = load_scenario(f)
    a = run_closed_loop(sc, controller_params(sc))
    b = run_closed_loop(load_scenario(PAPER), controller_params(load_scenario(PAPER)))
    assert a.outcome == "reached"
    assert [r[1:4] for r in a.rows] == [r[1:4] for r in b.rows]   # the counters wrapped; nothing else changed


def test_paper_figures_reproduces_section_iv(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hil.paper_figures", "--out", str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    for f in ("fig4_constant.png", "fig5_trajectory.png", "fig6_discrete.png", "fig6_paper.png"):
        assert (tmp_path / f).stat().st_size > 1000
    table = (tmp_path / "recovery_table.md").read_text()
    assert "| constant |" in table and "| discrete |" in table
    assert "T_max2 < T_max1 holds for discrete" in r.stdout or "does NOT hold for discrete" in r.stdout
    s = json.loads((tmp_path / "summary.json").read_text())
    assert all(s[k]["outcome"] == "reached" for k in ("constant", "paper", "discrete"))


def test_noisy_ranges_still_reach_without_collision(tmp_path):
    f = tmp_path / "noisy.toml"
    f.write_text(PAPER.read_text() + "\n[robot]\nrange_noise_std_m = 0.01\nnoise_seed = 7\n")
    sc = load_scenario(f)
    run = run_closed_loop(sc, controller_params(sc))
    assert run.outcome == "reached" and run.min_clearance_m > 0.03


@pytest.mark.parametrize("profile", ["lcnav", "odrive", "agilex"])
@pytest.mark.parametrize("scenario", ["paper", "gap", "corridor"])
def test_every_base_protocol_reaches_the_goal_on_every_scenario(profile, scenario):
    import dataclasses

    from firmware_py.params import params_from_tables
    sc = load_scenario(ROOT / "hil" / "scenarios" / f"{scenario}.toml")
    params = params_from_tables(base=controller_params(sc), base_table={"profile": profile})
    run = run_closed_loop(dataclasses.replace(sc, base=params.base), params)
    assert run.outcome == "reached" and run.min_clearance_m > 0.0
