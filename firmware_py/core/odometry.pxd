# See geometry.pxd.
from firmware_py.core.geometry cimport Pose


cdef class Odometry:
    cdef readonly object pose
    cdef readonly object last_ticks
