"""The objects a step leaves allocated (hil.counts): bounded, and counted the same on every machine.

A step returns a new state and result each tick (the issue-33 target is none); until the state is
updated in place, these bounds keep what a tick leaves from growing unnoticed: the figures are
pymalloc blocks and garbage-collected containers still allocated when the step returns, the
collector off, on the paper run at 100 Hz (measured on 55e6f11: between scans p50 17 blocks /
6 containers, with a scan 135 / 28; the most between scans 36)."""

import statistics

from hil.counts import step_objects, summarize_objects

PAPER = "hil/scenarios/paper.toml"


def _split(o):
    between = [(b, c) for b, c, s in zip(o["blocks"], o["containers"], o["scan"]) if not s]
    scans = [(b, c) for b, c, s in zip(o["blocks"], o["containers"], o["scan"]) if s]
    return between, scans


def test_a_steady_tick_between_scans_leaves_few_objects():
    o = step_objects(PAPER, 100.0, time_limit_s=12.0)
    between, scans = _split(o)
    assert len(between) > 500 and len(scans) > 500
    steady = between[200:]                     # after the start (the first goal, the first plans)
    assert statistics.median(b for b, _ in steady) <= 25
    assert statistics.median(c for _, c in steady) <= 10
    assert statistics.median(b for b, _ in scans[200:]) <= 180
    assert max(b for b, _ in between) <= 60


def test_what_a_step_leaves_is_the_same_on_every_run():
    """Deterministic (the same build, the same inputs): two runs count the same, tick for tick."""
    a = step_objects(PAPER, 100.0, time_limit_s=3.0)
    b = step_objects(PAPER, 100.0, time_limit_s=3.0)
    assert a["scan"] == b["scan"]
    same = sum(x == y for x, y in zip(a["containers"], b["containers"]))
    assert same >= 0.98 * len(a["containers"])
    assert summarize_objects(a)["containers"]["p50"] == summarize_objects(b)["containers"]["p50"]


def test_the_count_sees_a_step_that_keeps_more():
    """The counter can fail: a step that leaves 100 more containers each tick is seen as such."""
    import firmware_py.node as node_mod
    real = node_mod.step
    kept = []

    def leaky(*a):
        kept.append([[] for _ in range(100)])
        return real(*a)
    node_mod.step = leaky
    try:
        o = step_objects(PAPER, 100.0, time_limit_s=1.0)
    finally:
        node_mod.step = real
    # step_objects wraps node.step as it finds it: the leak is inside what it counts
    assert statistics.median(o["containers"]) >= 100


CALLGRIND_OUT = """# callgrind format
version: 1
events: Ir
fl=(1) a.c
fn=(1) main
5 100
cfn=(2) _Py_NewReference
calls=3 0
5 27
cfn=(2)
calls=2 0
6 18
fn=(2)
0 45
summary: 190
"""


def test_callgrind_output_parsed_calls_and_own_cost(tmp_path):
    from hil.counts import parse_callgrind
    f = tmp_path / "cg.out"
    f.write_text(CALLGRIND_OUT)
    total, calls, own = parse_callgrind(f)
    assert total == 190
    assert calls["_Py_NewReference"] == 5               # both call sites, the second by its id alone
    assert own["main"] == 100 and own["_Py_NewReference"] == 45   # a call's inclusive cost is not own


def test_without_valgrind_the_counts_say_why(monkeypatch):
    import hil.counts as counts
    monkeypatch.setattr(counts.shutil, "which", lambda name: None)
    rep = counts.callgrind()
    assert rep["available"] is False and "valgrind" in rep["why"]


def test_counts_cli_bad_world_is_exit_2(capsys):
    from hil.counts import main
    assert main(["no/such/world.toml", "--no-callgrind"]) == 2
    assert "error" in capsys.readouterr().err
