# See ../geometry.pxd.
cdef class Obstacle:
    cdef readonly object id
    cdef readonly object shape
    cdef readonly object r_cl
    cdef readonly object epsilon_m
    cdef readonly object members
    cdef readonly object group
    cdef readonly object terminal
    cdef readonly object vx
    cdef readonly object vy
