# See ../geometry.pxd.
cdef class Shape:
    cdef readonly object vertices
    cdef readonly object radius_m
