"""Suite-wide settings: hypothesis runs the same examples every time, whatever the machine's load.

``derandomize``: examples come from a fixed seed, so a run is reproducible and a failure recurs;
no deadline and no ``too_slow`` health check, since both measure wall-clock time, which a busy
machine stretches; no example database, so one run's failures do not change the next run.
"""

from hypothesis import HealthCheck, settings

settings.register_profile("lcnav", derandomize=True, deadline=None, database=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("lcnav")
