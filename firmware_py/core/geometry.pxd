# The declarations other compiled modules of the core cimport (typed reads of these values' fields
# from the object's struct). Every field is a Python object, as in the .py: the compiled build keeps
# the source's values (an int stays an int). setup.py's manifest makes a module that cimports this
# one run from source whenever this one does.
cdef class Pose:
    cdef readonly object x
    cdef readonly object y
    cdef readonly object theta


cdef class Circle:
    cdef readonly object x
    cdef readonly object y
    cdef readonly object radius
