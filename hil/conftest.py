"""Options for the scripted timing checks: ``pytest hil/ --can-interface socketcan --can-channel vcan0``."""

import pytest


def pytest_addoption(parser):
    g = parser.getgroup("lcnav timing checks (hil/test_timing_checks.py)")
    g.addoption("--can-interface", default=None, help="python-can interface (socketcan, udp_multicast...) or 'auto'")
    g.addoption("--can-channel", default=None, help="channel (vcan0, can0...)")
    g.addoption("--can-bitrate", type=int, default=None)
    g.addoption("--timing-rate", type=float, default=100.0, help="control rate in Hz (default 100)")
    g.addoption("--timing-duration", type=float, default=10.0, help="seconds (default 10)")
    g.addoption("--timing-rt", action="store_true", help="run controller, stimulus and cyclictest at SCHED_FIFO")
    g.addoption("--timing-thresholds", default=None, help="TOML with the rig's thresholds (default: hil/timing_thresholds.toml)")
    g.addoption("--timing-gross-only", action="store_true",
                help="assert only gross failures (no command frames, controller crash); report the rest")
    g.addoption("--timing-out", default=None, help="where the harness writes its report (default: a temp dir)")


@pytest.fixture(scope="session")
def timing_options(request):
    return request.config
