"""``@frozen``: ``@dataclass(frozen=True)`` with a constructor that costs what a plain one does.

For the frozen values built each tick outside the compiled core (the node's). The core's own values
(its state, tracks, poses, telemetry) are Cython extension types instead (``@cython.dataclasses.dataclass``
over ``@cython.cclass``; ``tests/test_value_types.py``), which no decorator applied at run time can make.

A tick builds a new state, telemetry and several small values. A frozen dataclass's
generated ``__init__`` assigns each field through ``object.__setattr__`` (to get past the frozen
``__setattr__``), ~0.1 µs a field: ~2 µs for ``ControllerState`` alone, about a quarter of a tick
between scans. ``@frozen`` keeps everything ``dataclass(frozen=True)`` generates (eq, hash, repr,
the frozen ``__setattr__``/``__delattr__``, ``fields``, ``replace``) and swaps only ``__init__`` for one
that fills the instance ``__dict__`` directly, with the same signature and defaults.

Classes it cannot speed up safely (``__post_init__``, ``default_factory``, ``InitVar``, keyword-only
or non-init fields, ``slots``) keep dataclasses' own ``__init__``.
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, Callable, TypeVar, overload

T = TypeVar("T")

if sys.version_info >= (3, 11):        # tells mypy (and mypyc) that @frozen makes a dataclass
    from typing import dataclass_transform
else:                                   # 3.10: only type checkers read it
    def dataclass_transform(**_kwargs: Any) -> Callable[[T], T]:
        return lambda f: f

_FIELD = getattr(dataclasses, "_FIELD")   # the marker of an ordinary field (dataclasses' own)


def _fast_init(cls: type) -> Callable[..., None] | None:
    if "__post_init__" in vars(cls) or "__slots__" in vars(cls):
        return None
    flds = [f for f in vars(cls)[dataclasses._FIELDS].values()  # type: ignore[attr-defined]
            if f._field_type is not dataclasses._FIELD_CLASSVAR]  # type: ignore[attr-defined]
    names = []
    defaults: dict[str, Any] = {}
    for f in flds:
        if f._field_type is not _FIELD or not f.init or f.kw_only or \
                f.default_factory is not dataclasses.MISSING:
            return None
        if f.default is not dataclasses.MISSING:
            defaults[f"_default_{f.name}"] = f.default
            names.append(f"{f.name}=_default_{f.name}")
        else:
            names.append(f.name)
    body = "".join(f"    d[{f.name!r}] = {f.name}\n" for f in flds) or "    pass\n"
    src = f"def __init__(self, {', '.join(names)}):\n    d = self.__dict__\n{body}"
    ns: dict[str, Any] = dict(defaults)
    exec(src, ns)  # noqa: S102 - the same technique dataclasses uses to build __init__
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__  # type: ignore[misc]
    return init


@overload
@dataclass_transform(frozen_default=True)
def frozen(cls: type[T]) -> type[T]: ...
@overload
@dataclass_transform(frozen_default=True)
def frozen(cls: None = None, **kwargs: Any) -> Callable[[type[T]], type[T]]: ...


@dataclass_transform(frozen_default=True)
def frozen(cls: type[T] | None = None, **kwargs: Any) -> Any:
    """Decorator: a frozen dataclass with a fast ``__init__`` (see the module docstring)."""
    def wrap(c: type[T]) -> type[T]:
        c = dataclasses.dataclass(frozen=True, **kwargs)(c)
        init = _fast_init(c)
        if init is not None:
            c.__init__ = init  # type: ignore[method-assign]
        return c
    return wrap if cls is None else wrap(cls)
