# See geometry.pxd.
cdef class GainState:
    cdef readonly object k1
    cdef readonly object V_prev
    cdef readonly object V_bs
    cdef readonly object V_target
    cdef readonly object recovering
    cdef readonly object guarantee_void
    cdef readonly object sp_ref
    cdef readonly object moved


cdef class Adaptation:
    cdef readonly object k1
    cdef readonly object V_target
    cdef readonly object feasible
