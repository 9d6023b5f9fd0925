"""The controller's pure core: the control step and everything it calls.

No clock, no randomness, no I/O, no CAN: ``step(params, state, inputs, T)`` is a function of its
arguments. The shell around it (``firmware_py.node``, ``bases``, ``runtime``) brings the bus, the
codec, the base's protocol and the scheduler. Built with Cython where a compiler is present
(``firmware_py.core.compiled``), run as plain Python otherwise: the Python source is the only source.
"""
