"""pytest-benchmark: one control step, one closed-loop second. Figures only, never asserted.

    .venv/bin/python -m pytest hil/benchmarks --benchmark-enable

In the default test run (``--benchmark-disable``) each body runs once, as a smoke test.
"""

import platform

from firmware_py import initial_state, step
from firmware_py.core.geometry import Pose
from firmware_py.core.step import Inputs, Target
from hil.loop import controller_params, run_closed_loop
from plant_sim import Plant, load_scenario
from hil.paper_figures import DEFAULT_SCENARIO


def _machine(benchmark):
    benchmark.extra_info["machine"] = f"{platform.machine()} {platform.processor() or ''} {platform.python_version()}"


def _mid_run_state(perception: str):
    """Controller state and inputs 6 s into the paper scenario: tracks exist, avoidance is active."""
    sc = load_scenario(DEFAULT_SCENARIO)
    params = controller_params(sc, {"perception": perception})
    plant = Plant(sc.robot, sc.world, *sc.start)
    state = initial_state(params, Pose(*sc.start), Target(*sc.target))
    oracle = tuple(__import__("firmware_py.core.geometry", fromlist=["Circle"]).Circle(o.x, o.y, o.radius)
                   for o in sc.world.obstacles) if perception == "oracle" else ()
    for _ in range(600):
        inp = Inputs(*plant.encoders(), plant.ranges(), oracle)
        res = step(params, state, inp, 0.01)
        state = res.state
        plant.command(res.command.left_rad_s, res.command.right_rad_s)
        plant.advance(0.01)
    return params, state, Inputs(*plant.encoders(), plant.ranges(), oracle)


def test_bench_control_step_ranges(benchmark):
    _machine(benchmark)
    params, state, inp = _mid_run_state("ranges")
    res = benchmark(step, params, state, inp, 0.01)
    assert res.state.tick == state.tick + 1


def test_bench_control_step_no_new_scan(benchmark):
    """A tick between scans (RANGES come at 50 Hz): odometry, selection, set-point, law, limits."""
    _machine(benchmark)
    params, state, inp = _mid_run_state("ranges")
    from dataclasses import replace
    inp = replace(inp, ranges_m=None)
    res = benchmark(step, params, state, inp, 0.01)
    assert res.state.tick == state.tick + 1


def test_bench_control_step_oracle(benchmark):
    _machine(benchmark)
    params, state, inp = _mid_run_state("oracle")
    res = benchmark(step, params, state, inp, 0.01)
    assert res.state.tick == state.tick + 1


def test_bench_closed_loop_one_second(benchmark):
    """100 ticks of controller + plant (paper scenario, from the start)."""
    _machine(benchmark)
    sc = load_scenario(DEFAULT_SCENARIO)
    params = controller_params(sc)
    run = benchmark(run_closed_loop, sc, params, 100.0, 0.99)
    assert len(run.rows) == 100


def _node_pair():
    from firmware_py import Params
    from firmware_py.node import ControllerNode
    from plant_sim.node import PlantNode
    sc = load_scenario(DEFAULT_SCENARIO)
    ctrl = ControllerNode(Params(), 0.01, start=Pose(*sc.start), target=Target(*sc.target), keep_record=False)
    plant = PlantNode(sc, 0.01)
    for _ in range(600):
        for f in plant.frames():
            ctrl.receive(f)
        for f in ctrl.tick():
            plant.receive(f)
        plant.advance()
    return ctrl, plant


def _cycle_bench(benchmark, scan: bool):
    """The controller's side of consecutive real ticks; the plant is stepped in the (untimed) setup,
    so every round gets fresh frames (replaying one tick's frames would be stale data, rightly rejected)."""
    ctrl, plant = _node_pair()
    box = {"out": []}

    def setup():
        while True:
            for f in box["out"]:
                plant.receive(f)
            plant.advance()
            if (plant.k % plant.range_every == 0) == scan:
                return (plant.frames(),), {}
            for f in plant.frames():   # a tick of the other kind: run it, untimed
                ctrl.receive(f)
            box["out"] = ctrl.tick()

    def cycle(frames):
        for f in frames:
            ctrl.receive(f)
        box["out"] = out = ctrl.tick()
        return out
    out = benchmark.pedantic(cycle, setup=setup, rounds=300, iterations=1)
    assert len(out) >= 4 and ctrl.records is None and ctrl.e2e_errors == 0 and ctrl.implausible == 0


def test_bench_full_cycle_scan_tick(benchmark):
    """Controller side of one tick with a fresh scan: decode + E2E-check 5 frames, step, encode 4-5 frames."""
    _machine(benchmark)
    _cycle_bench(benchmark, scan=True)


def test_bench_full_cycle_no_scan_tick(benchmark):
    """Controller side of one tick between scans: decode + check ENCODERS, step, encode 4-5 frames."""
    _machine(benchmark)
    _cycle_bench(benchmark, scan=False)


import pytest  # noqa: E402


@pytest.mark.parametrize("backend", ["compiled", "cantools"])
def test_bench_codec_encode_decode(benchmark, backend):
    """One WHEEL_CMD: encode (range-checked, E2E counter + CRC), E2E check, decode; both codec backends."""
    from can_db.codec import Codec, WheelCmd
    _machine(benchmark)
    tx, rx = Codec(backend=backend), Codec(backend=backend)

    def roundtrip():
        m = tx.encode(WheelCmd(1.0, -1.0, 7, 3))
        rx.check(m)
        return rx.decode(m)
    assert benchmark(roundtrip).tick == 7
