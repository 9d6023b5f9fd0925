# See ../geometry.pxd.
from firmware_py.core.geometry cimport Pose
