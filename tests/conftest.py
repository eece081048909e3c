"""Suite-wide settings.  Single-threaded OpenBLAS, as the CLI sets it: the GP baseline's small solves run
7x slower with a thread pool on two cores (docs/ARCHITECTURE.md), and the suite shares the machine."""

import os

import pytest

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


@pytest.fixture(scope="session", autouse=True)
def cloth_kernel_compiled():
    """Compile (cold cache: ~5 s) or load the twin's cloth kernel before any test runs.  Otherwise the
    first twin test pays the compile, and numba holds the GIL while it compiles: a console worker still
    compiling when its test ends starves the next test's threads (the UR5 driver's watchdog among
    them: seen as 'watchdog expired' on fresh clones only)."""
    from robot.sim.world import TwinWorld

    TwinWorld("towel-test", 0)
