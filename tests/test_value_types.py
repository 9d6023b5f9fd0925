"""The core's per-tick values (state, tracks, poses, telemetry, ...) are frozen dataclasses in both
builds: Cython extension types when compiled (``@cython.dataclasses.dataclass`` over
``@cython.cclass``: fields in the object's struct, a constructor in C, no instance ``__dict__``),
stdlib dataclasses as plain Python. The semantics a caller relies on are the same in both."""

import dataclasses
import importlib
import math

import pytest

from firmware_py.core.geometry import Circle, Pose
from firmware_py.core.perception import Track
from firmware_py.core.telemetry import Mode

#: (module, class): every value type of the core, with a minimal constructor call's arguments
TYPES = [
    ("geometry", "Pose", (1.0, 2.0, 0.5)),
    ("geometry", "Circle", (1.0, 2.0, 0.3)),
    ("step", "Target", (4.0, 5.0, 0.1)),
    ("step", "Inputs", (10, 20)),
    ("step", "WheelCommand", (1.0, -1.0)),
    ("selection", "Behaviour", (Mode.ATTRACTION,)),
    ("supervisor", "Decision", ()),
    ("gain", "Adaptation", (1.5, 0.2, True)),
    ("avoidance.shapes", "Shape", (((0.0, 0.0), (1.0, 0.0)), 0.0)),
    ("motion", "Motion", (0.0, 0.0, 0.1, 0.0, 0.25, (1.0,) * 15, 3, 0.0, 0.0, 1)),
    # the parts of the controller's state, each owned by the module that updates it
    ("odometry", "Odometry", (Pose(0.0, 0.0, 0.0),)),
    ("gain", "GainState", (1.5,)),
    ("perception", "PerceptionState", ()),
    ("route", "RouteState", ()),
    ("step", "Progress", ()),
]


def _cls(mod: str, name: str) -> type:
    return getattr(importlib.import_module(f"firmware_py.core.{mod}"), name)


def _compiled(mod: str) -> bool:
    """Whether the module in use is the compiled one (its file, not ``core.build()``'s record, which
    another test's finder calls may have changed)."""
    return not str(importlib.import_module(f"firmware_py.core.{mod}").__file__).endswith(".py")


@pytest.mark.parametrize("mod,name,args", TYPES, ids=[t[1] for t in TYPES])
def test_a_value_type_is_a_frozen_dataclass_in_either_build(mod, name, args):
    cls = _cls(mod, name)
    a, b = cls(*args), cls(*args)
    assert dataclasses.is_dataclass(cls) and a == b and hash(a) == hash(b) and a is not b
    first = dataclasses.fields(cls)[0].name
    with pytest.raises(AttributeError):        # FrozenInstanceError as Python, not writable compiled
        setattr(a, first, 7)
    changed = dataclasses.replace(a, **{first: 7})
    assert getattr(changed, first) == 7 and changed != a and getattr(a, first) != 7
    assert repr(a).startswith(f"{name}(")
    # compiled: an extension type (its fields in the object, not in a per-instance dict)
    assert hasattr(a, "__dict__") is not _compiled(mod)


def test_the_controller_state_keeps_its_defaults_and_its_caches_out_of_eq():
    from firmware_py.core.gain import GainState
    from firmware_py.core.odometry import Odometry
    from firmware_py.core.step import ControllerState
    s = ControllerState(0, Odometry(Pose(0.0, 0.0, 0.0)), None, GainState(1.0))
    assert s.progress.best_m == math.inf and s.perception.tracks == () and not s.gain.guarantee_void
    assert s.route.plan is None and s.odometry.last_ticks is None and s.gain.k1 == 1.0
    cached = dataclasses.replace(s, route=dataclasses.replace(s.route, memory=("cache",)),
                                 perception=dataclasses.replace(s.perception, conts=("cache",)))
    assert cached == s and hash(cached) == hash(s)                  # caches, not state
    assert dataclasses.replace(s, tick=1) != s
    assert dataclasses.replace(s, gain=GainState(1.0, V_bs=0.5)) != s   # a part's field is state


def test_a_tracks_shape_is_made_once_and_is_no_part_of_its_value():
    wall = Track(3, Circle(0.5, 0.0, 0.5), ((0.0, 0.0), (1.0, 0.0)), 7, segment=(0.0, 0.0, 1.0, 0.0))
    sh = wall.shape
    assert sh is wall.shape and sh.vertices == ((0.0, 0.0), (1.0, 0.0)) and sh.radius_m == 0.0
    twin = Track(3, Circle(0.5, 0.0, 0.5), ((0.0, 0.0), (1.0, 0.0)), 7, segment=(0.0, 0.0, 1.0, 0.0))
    assert twin == wall and hash(twin) == hash(wall)                # one has its cache filled, one not
    moved = dataclasses.replace(wall, segment=(0.0, 0.0, 2.0, 0.0))
    assert moved.shape.vertices[1] == (2.0, 0.0)                    # replace() starts a new cache
    post = Track(4, Circle(1.0, 1.0, 0.2), ((1.0, 1.2),), 7)
    assert post.shape is post.circle
    with pytest.raises(TypeError):
        Track(4, Circle(1.0, 1.0, 0.2), ((1.0, 1.2),), 7, _shape=None)   # not an argument
