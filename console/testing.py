"""Test doubles for the console's own tests — never wired into the product.

``ScriptedExecutor`` and ``ScriptedSensor`` stand in for the arm and the camera while a pilot test
drives the screens; they say plainly what they are.  The sensor's coverage is a seeded random sequence
that ignores the fling parameters entirely (it is not a model of anything): it only exercises the
runner's phases and the screens.  Tests that need physics use the twin backend instead.
"""

from __future__ import annotations

import asyncio
import functools
import threading
import time
from collections.abc import Callable

import numpy as np

from console.backends import Backend, BackendOptions
from core.protocols import CameraError, CoverageReading, FailureCode, FlingOutcome


class ScriptedExecutor:
    """Each ``execute`` takes ``motion_s`` (interruptible by ``request_stop``) and succeeds, except the
    calls listed in ``failures`` (0-based call index -> FailureCode).  While ``hold`` is set, calls from
    index ``hold_from`` on stay "in motion" until stopped or released (tests of the stop key)."""

    def __init__(self, motion_s: float = 0.0, failures: dict[int, FailureCode] | None = None,
                 hold: threading.Event | None = None, hold_from: int = 0):
        self.motion_s = motion_s
        self.failures = dict(failures or {})
        self.hold = hold
        self.hold_from = hold_from
        self.calls = 0
        self.moving = threading.Event()
        self.stop_requests = 0
        self._stop = threading.Event()

    def execute(self, params) -> FlingOutcome:
        call = self.calls
        self.calls += 1
        self._stop.clear()
        self.moving.set()
        try:
            deadline = time.monotonic() + self.motion_s
            held = self.hold is not None and call >= self.hold_from
            while time.monotonic() < deadline or (held and self.hold.is_set()):
                if self._stop.wait(0.005):
                    return FlingOutcome(FailureCode.STOPPED, "stop requested during the scripted motion")
            failure = self.failures.get(call)
            if failure is not None:
                return FlingOutcome(failure, f"scripted {failure.value} on call {call}")
            return FlingOutcome(durations_s={"cycle": self.motion_s})
        finally:
            self.moving.clear()

    def request_stop(self) -> None:
        self.stop_requests += 1
        self._stop.set()


class ScriptedSensor:
    """Coverage drawn from N(mean, std) with a fixed seed, independent of what the arm did; raises
    CameraError on the calls listed in ``camera_failures``.  With ``frame_hw``, each reading also carries
    a synthetic frame (``vision.synthetic``: a red garment on a table) and that garment's true mask, as a
    camera sensor's reading does, to be stored with the trial."""

    def __init__(self, seed: int = 0, mean: float = 0.6, std: float = 0.05,
                 camera_failures: tuple[int, ...] = (), frame_hw: tuple[int, int] | None = None):
        self.rng = np.random.default_rng(seed)
        self.mean, self.std = mean, std
        self.camera_failures = set(camera_failures)
        self.frame_hw = frame_hw
        self.calls = 0

    def measure(self) -> CoverageReading:
        call = self.calls
        self.calls += 1
        if call in self.camera_failures:
            raise CameraError(f"scripted camera failure on call {call}")
        coverage = float(np.clip(self.rng.normal(self.mean, self.std), 0.0, 1.0))
        if self.frame_hw is None:
            return CoverageReading(coverage)
        from vision.synthetic import SyntheticGarment, synthetic_frame

        frame, mask = synthetic_frame(*self.frame_hw, SyntheticGarment(), self.rng)
        return CoverageReading(coverage, frame=frame, mask=mask)


def corner_markers(frame: np.ndarray, side_px: int) -> list[tuple[float, float]]:
    """Paste ArUco markers DICT_4X4_50 #0..3 (white quiet zone included) at the frame's corners, TL, TR,
    BR, BL; returns their centres in pixels."""
    import cv2

    h, w = frame.shape[:2]
    quiet = max(2, side_px // 4)
    m = side_px + quiet  # closer to the frame's edge, the detector's adaptive threshold misses them
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    centres = []
    for i, (cx, cy) in enumerate([(m, m), (w - m, m), (w - m, h - m), (m, h - m)]):
        half = side_px // 2
        frame[cy - half - quiet:cy + half + quiet, cx - half - quiet:cx + half + quiet] = 255
        marker = cv2.aruco.generateImageMarker(d, i, 2 * half)
        frame[cy - half:cy + half, cx - half:cx + half] = marker[..., None]
        centres.append((cx - 0.5, cy - 0.5))  # pixel centres at integer coordinates
    return centres


def scripted_backend_factory(executor: ScriptedExecutor, sensor: ScriptedSensor,
                             recover: Callable[[], str] | None = None, frame_hw: tuple[int, int] = (120, 160),
                             garment_bgr: tuple[int, int, int] = (40, 40, 190), marker_px: int = 0,
                             ) -> Callable[[BackendOptions, str, int], Backend]:
    """A backend factory for ``create_app``: the scripted arm and sensor, and a synthetic camera (a red
    garment on a textured table, from ``vision.synthetic``; ``garment_bgr`` close to the table's grey
    makes a poor calibration; ``marker_px`` > 0: ArUco markers that size at the corners, see
    :func:`corner_markers`) for the Camera & HSV screen."""
    from vision.camera import CallableSource
    from vision.synthetic import SyntheticGarment, synthetic_frame
    from vision.table import TableRegion

    def factory(options: BackendOptions, garment: str, seed: int) -> Backend:
        rng = np.random.default_rng(seed)
        garment_look = SyntheticGarment(colour_bgr=garment_bgr)

        def grab() -> np.ndarray:
            frame = synthetic_frame(*frame_hw, garment_look, rng)[0]
            if marker_px:
                corner_markers(frame, marker_px)
            return frame

        source = CallableSource(grab, name="synthetic test camera")
        return Backend(kind="scripted-test-double", label="scripted test double (no physics)",
                       executor=executor, source=source, make_sensor=lambda calibration, region: sensor,
                       default_region=TableRegion.whole_frame, recover=recover,
                       limits_text="joint speed <= 3.14 rad/s (scripted test double)", closers=[source.close])

    return factory


async def wait_until(pilot, predicate: Callable[[], bool], timeout_s: float = 30.0, what: str = "") -> None:
    """Let the app run until ``predicate()`` holds; fail with ``what`` after ``timeout_s``.  A widget the
    predicate queries may not be composed yet (a screen is on the stack before its children mount): that
    counts as "not yet"."""
    deadline = time.monotonic() + timeout_s
    while not _holds(predicate):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what or predicate}; "
                                 f"{_app_state(pilot.app)}")
        await pilot.pause(0.02)


def showing(app, screen: type | str) -> bool:
    """``screen`` (a class, or a class's name) is on top and composed: pushed screens join the stack
    before their widgets mount."""
    top = app.screen
    is_it = type(top).__name__ == screen if isinstance(screen, str) else isinstance(top, screen)
    return is_it and top.is_mounted


def notified(app, text: str) -> bool:
    """A notification (toast) whose message contains ``text`` has been posted."""
    return any(text in str(n.message) for n in list(app._notifications))


def _holds(predicate: Callable[[], bool]) -> bool:
    from textual.css.query import NoMatches

    try:
        return bool(predicate())
    except NoMatches:
        return False


def _app_state(app) -> str:
    """What a timed-out test saw: the screen, its notifications and the last trials, for triage."""
    records = getattr(app, "records", [])[-3:]
    trials = "; ".join(f"#{r.idx} {r.status.value} {r.failure.value if r.failure else ''} {r.message}".strip()
                       for r in records) or "none"
    notes = " | ".join(str(n.message) for n in list(app._notifications)[-3:]) or "none"
    return f"screen {type(app.screen).__name__}, last trials: {trials}, last notifications: {notes}"


async def press_button(pilot, selector: str) -> None:
    """Focus the button and press Enter, as a keyboard-only operator does (mouse is optional over SSH)."""
    from textual.widgets import Button

    await wait_until(pilot, lambda: bool(pilot.app.screen.query(selector)), 10, selector)
    button = pilot.app.screen.query_one(selector, Button)
    # a Button ignores Enter while its 0.2 s "-active" effect from the last press lasts
    await wait_until(pilot, lambda: not button.disabled and not button.has_class("-active"), 10,
                     f"{selector} to be enabled")
    button.focus()
    await pilot.pause()
    await pilot.press("enter")


async def through_grasp_to_safety(pilot) -> None:
    """From a calibrated Camera & HSV screen through the Grasp step (the gripper must report the
    garment held) to the Safety check."""
    app = pilot.app
    await pilot.press("ctrl+n")
    await wait_until(pilot, lambda: showing(app, "GraspScreen"), what="the Grasp screen")
    await wait_until(pilot, lambda: app.screen.query_one("GripperPanel").grasp_ok, what="the grasp reading")
    await pilot.press("ctrl+n")
    await wait_until(pilot, lambda: showing(app, "SafetyScreen") and app.screen.grasp_known,
                     what="the Safety screen and its gripper reading")


async def drive_new_session(pilot, garment: str, *, settle_s: float = 30.0) -> None:
    """From the Sessions screen through Garment, Camera & HSV (auto-calibration), Grasp (the gripper
    must report the garment held) and the Safety check to the start of learning, with the keys and
    fields an operator uses."""
    from textual.widgets import Input

    app = pilot.app
    await pilot.press("n")
    await wait_until(pilot, lambda: showing(app, "GarmentScreen"), what="the Garment screen")
    app.screen.query_one("#name", Input).value = garment
    await pilot.press("ctrl+n")
    await wait_until(pilot, lambda: showing(app, "CameraScreen"), what="the Camera screen")
    await pilot.press("ctrl+t")
    await wait_until(pilot, lambda: app.controller.calibration.problem() == "", settle_s, "auto-calibration")
    await through_grasp_to_safety(pilot)
    await pilot.press("1", "2", "3")  # the three confirmations, each by its own key
    await pilot.press("ctrl+g")
    await wait_until(pilot, lambda: app.controller.session is not None and app.current_mode != "sessions",
                     what="the session's screens")


def _choose_and_calibrate(ctl, garment: str) -> None:
    """The Garment and Camera steps by the controller calls their screens make: the twin library's
    ``garment`` with its library defaults and the default settings (what the Garment screen's form holds
    for it), then the auto-calibration on the backend's camera (the Camera screen's ^T)."""
    from console.settings import GarmentChoice, SessionSettings

    spec = next(g for g in ctl.garment_library() if g.name == garment)
    choice = GarmentChoice(spec.name, spec.category, spec.role, spec.default_grasp)
    ctl.choose_garment(choice, SessionSettings())
    ctl.calibration.auto_calibrate()
    assert ctl.calibration.problem() == "", ctl.calibration.problem()


async def start_session(pilot, garment: str) -> None:
    """Start a new session on ``garment`` without the setup screens, for tests whose subject is what
    happens once a session runs (each setup screen costs the event loop about a CPU second to compose;
    ``drive_new_session`` and the setup screens' own tests go through them): the Garment and Camera
    steps by their controller calls, then the Safety screen's start command."""
    from console.messages import StartSession

    app = pilot.app
    _choose_and_calibrate(app.controller, garment)
    app.post_message(StartSession())
    await wait_until(pilot, lambda: app.controller.session is not None and app.current_mode != "sessions",
                     what="the session's screens")


async def open_safety_step(pilot, garment: str) -> None:
    """The Safety check for a new session on ``garment``, shown as the Grasp step's ^N shows it, the
    Garment and Camera steps done by their controller calls (as ``start_session``), for tests of the
    Safety screen itself; waits for the screen and its gripper reading (``through_grasp_to_safety``)."""
    from console.messages import ShowSetupStep

    app = pilot.app
    _choose_and_calibrate(app.controller, garment)
    app.post_message(ShowSetupStep("safety"))
    await wait_until(pilot, lambda: showing(app, "SafetyScreen") and app.screen.grasp_known,
                     what="the Safety screen and its gripper reading")


def sync(test: Callable) -> Callable:
    """Run an ``async def`` pilot test under plain pytest (no async plugin is a dependency)."""

    @functools.wraps(test)
    def run(*args, **kwargs):
        return asyncio.run(test(*args, **kwargs))

    return run
