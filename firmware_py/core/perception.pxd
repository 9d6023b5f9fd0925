# See geometry.pxd.
from firmware_py.core.geometry cimport Circle, Pose


cdef class Track:
    cdef readonly object id
    cdef readonly object circle
    cdef readonly object points
    cdef readonly object last_seen_tick
    cdef readonly object cells
    cdef readonly object sums
    cdef readonly object segment
    cdef readonly object ticks
    cdef readonly object motion
    cdef readonly object checked_tick
    cdef readonly object beams
    cdef readonly object suspect_tick
    cdef readonly object refuted
    cdef readonly object _shape


cdef class PerceptionState:
    cdef readonly object tracks
    cdef readonly object next_track_id
    cdef readonly object near
    cdef readonly object near_cells
    cdef readonly object free
    cdef readonly object rays_hist
    cdef readonly object conts
