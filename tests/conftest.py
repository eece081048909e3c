"""Suite-wide settings.  Single-threaded OpenBLAS, as the CLI sets it: the GP baseline's small solves run
7x slower with a thread pool on two cores (docs/ARCHITECTURE.md), and the suite shares the machine.

The suite runs on two pytest-xdist workers (pyproject's addopts: ``-n 2 --dist loadgroup``): most of its
time is waiting (Textual pilots, emulator and driver processes, subprocesses), not CPU.  Two kinds of
tests must not be split or crowded:

- the tests of a live UR driver against the controller emulator (its 10 Hz watchdog and 125-500 Hz
  streams, files in ``REALTIME_FILES``) run one at a time with the other worker held back between two
  of its tests, so they see what they see in a one-process run — never a second test beside them;
- the tests that read one module-scoped fixture worth tens of seconds (``SHARED_FIXTURES``) go to one
  worker, which builds it once.
"""

import contextlib
import fcntl
import os
from pathlib import Path

import pytest

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

REALTIME_FILES = frozenset({"test_robot_ur5.py", "test_console_ur5.py", "test_console_grasp.py",
                            "test_robot_robotiq.py", "test_robot_emulator.py"})
SHARED_FIXTURES = frozenset({"tiny_all"})  # tests/test_studies.py: the shared tiny `study all`


def _realtime(item) -> bool:
    return item.get_closest_marker("realtime") is not None


def pytest_configure(config):
    config.addinivalue_line("markers", "realtime: drives a live UR driver against the emulator; runs with "
                                       "no other test beside it (tests/conftest.py)")


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in REALTIME_FILES:
            item.add_marker(pytest.mark.realtime)
            item.add_marker(pytest.mark.xdist_group("realtime"))
        shared = SHARED_FIXTURES.intersection(getattr(item, "fixturenames", ()))
        if shared and not _realtime(item):
            item.add_marker(pytest.mark.xdist_group(sorted(shared)[0]))


class _Room:
    """Between the xdist workers of one run: a realtime test holds the room alone (and keeps it through
    a run of consecutive realtime tests), every other test shares it.  A turnstile gives the one
    waiting alone precedence: the other worker enters no new test while it waits.  Without xdist (one
    process, ``-p no:xdist`` or ``-n 0``) there is no room: the tests run one at a time anyway."""

    def __init__(self, folder: Path):
        self._room = open(folder / "flinglab-tests-room.lock", "a+")  # noqa: SIM115 (held for the run)
        self._turnstile = open(folder / "flinglab-tests-turnstile.lock", "a+")  # noqa: SIM115
        self.held: str | None = None

    def enter(self, alone: bool) -> None:
        if self.held == ("alone" if alone else "shared"):
            return
        self.leave()
        fcntl.flock(self._turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(self._room, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            fcntl.flock(self._turnstile, fcntl.LOCK_UN)
        self.held = "alone" if alone else "shared"

    def leave(self) -> None:
        if self.held is not None:
            fcntl.flock(self._room, fcntl.LOCK_UN)
            self.held = None


_room: _Room | None = None


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    global _room
    if not hasattr(item.config, "workerinput"):
        return  # not an xdist worker
    if _room is None:
        # this run's folder (pytest-of-<user>/pytest-<n>), parent of every worker's own (popen-gw<i>)
        _room = _Room(item.config._tmp_path_factory.getbasetemp().parent)
    _room.enter(alone=_realtime(item))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_teardown(item, nextitem):
    yield
    # a realtime test keeps the room for the next realtime test; a shared one gives it back after each
    # test, so that a realtime test waiting on the other worker gets in at once
    if _room is not None and not (_realtime(item) and nextitem is not None and _realtime(nextitem)):
        _room.leave()


def pytest_unconfigure(config):
    if _room is not None:
        with contextlib.suppress(OSError):
            _room.leave()


@pytest.fixture(scope="session", autouse=True)
def cloth_kernel_compiled():
    """Compile (cold cache: ~5 s) or load the twin's cloth kernel before any test runs.  Otherwise the
    first twin test pays the compile, and numba holds the GIL while it compiles: a console worker still
    compiling when its test ends starves the next test's threads (the UR5 driver's watchdog among
    them: seen as 'watchdog expired' on fresh clones only)."""
    from robot.sim.world import TwinWorld

    TwinWorld("towel-test", 0)
