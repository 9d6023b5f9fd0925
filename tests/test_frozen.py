"""@frozen keeps dataclass(frozen=True) semantics with its faster constructor; solve_sym3 solves."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from firmware_py.core.frozen import frozen
from firmware_py.core.perception import solve_sym3


@frozen
class _P:
    x: float
    y: float = 2.0
    tags: tuple[str, ...] = ()


def test_frozen_keeps_dataclass_semantics():
    p = _P(1.0)
    assert (p.x, p.y, p.tags) == (1.0, 2.0, ())
    assert _P(1.0, y=3.0) == _P(x=1.0, y=3.0) and hash(_P(1.0)) == hash(_P(1.0))
    assert dataclasses.replace(p, y=5.0) == _P(1.0, 5.0)
    assert [f.name for f in dataclasses.fields(_P)] == ["x", "y", "tags"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.x = 2.0  # type: ignore[misc]
    with pytest.raises(TypeError):
        _P()  # type: ignore[call-arg]
    with pytest.raises(TypeError):
        _P(1.0, 2.0, (), 4)  # type: ignore[call-arg]
    assert repr(p) == "_P(x=1.0, y=2.0, tags=())"


def test_frozen_falls_back_where_it_cannot_help():
    @frozen
    class Q:
        x: int

        def __post_init__(self):
            if self.x < 0:
                raise ValueError("negative")
    with pytest.raises(ValueError):
        Q(-1)

    @frozen
    class R:
        x: list = dataclasses.field(default_factory=list)
    assert R().x == [] and R().x is not R().x


_f = st.floats(-10.0, 10.0)


@settings(max_examples=300, deadline=None)
@given(m=st.lists(_f, min_size=9, max_size=9), r=st.lists(_f, min_size=3, max_size=3))
def test_solve_sym3_matches_numpy(m, r):
    a = np.array(m).reshape(3, 3)
    spd = a @ a.T + 0.1 * np.eye(3)            # symmetric positive definite, reasonably conditioned
    x = solve_sym3(spd[0, 0], spd[0, 1], spd[0, 2], spd[1, 1], spd[1, 2], spd[2, 2], *r)
    assert x is not None
    assert np.allclose(spd @ np.array(x), np.array(r), atol=1e-7 * max(1.0, np.abs(spd).max() * np.abs(x).max()))


def test_solve_sym3_reports_singular():
    assert solve_sym3(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 3.0) is None
    assert solve_sym3(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0) is None
