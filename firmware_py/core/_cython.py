"""The names of Cython's pure-Python mode, doing nothing: what the core's ``import cython`` gets
where Cython is not installed (with Cython installed, its own shadow module does the same).
The core then runs as the plain Python it is; the compiled build reads these names as C types."""

compiled = False
double = float
bint = bool
Py_ssize_t = int
longlong = long = int
int = int  # noqa: A001 - Cython's C int, a Python int here


def locals(**_types):  # noqa: A001
    return lambda f: f


def returns(_type):
    return lambda f: f


def cfunc(f):
    return f


ccall = inline = cfunc


def declare(_type=None, value=None, **_kw):
    return value


def exceptval(*_a, **_kw):
    return lambda f: f


def boundscheck(_flag):
    return lambda f: f


wraparound = cdivision = boundscheck


def cclass(c):
    return c


class dataclasses:  # noqa: N801 - Cython's ``cython.dataclasses``: the standard library's here
    from dataclasses import dataclass, field
