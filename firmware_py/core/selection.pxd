# The value types of other modules the action selection reads field by field (see geometry.pxd).
from firmware_py.core.avoidance.obstacles cimport Obstacle
from firmware_py.core.avoidance.shapes cimport Shape
from firmware_py.core.geometry cimport Circle, Pose
