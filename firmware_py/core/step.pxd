# The value types of other modules the step reads field by field (see geometry.pxd).
from firmware_py.core.geometry cimport Circle, Pose
from firmware_py.core.gain cimport Adaptation, GainState
from firmware_py.core.odometry cimport Odometry
from firmware_py.core.perception cimport PerceptionState, Track
from firmware_py.core.route cimport RouteState
