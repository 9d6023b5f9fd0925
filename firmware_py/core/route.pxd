# See geometry.pxd.
cdef class RouteState:
    cdef readonly object seen
    cdef readonly object aim
    cdef readonly object plan
    cdef readonly object plan_for
    cdef readonly object plan_held
    cdef readonly object plan_units
    cdef readonly object memory
    cdef readonly object tried
    cdef readonly object escape
