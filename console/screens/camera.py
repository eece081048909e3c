"""Camera & HSV: live frame and mask preview (half blocks, at most 2 Hz), the table region, HSV ranges
by keys (up/down ±1, page up/down ±10 in a focused field) or typed, auto-calibration from the garment
laid flat, capture of the 100 % reference, and the calibration-quality warning.

The table region is set one of three ways (^O cycles them): a rectangle typed as x0 y0 x1 y1; a polygon
whose corners are moved by keys (drawn numbered on the frame, the selected one ringed); or the four
ArUco markers taped at the table's corners, looked for in every preview frame and drawn where found,
taken as the region with ^L.  The region is stored with the calibration and coverage is measured in it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import ClassVar

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.widgets import Button, ContentSwitcher, Footer, Input, Label, Select, Static

from console.calibration import HSV_FIELDS, REGION_METHODS, Preview
from console.components.corner_editor import CornerEditor
from console.components.halfblock import HalfBlockImage, HalfBlocks, half_blocks
from console.components.title import TitleBar
from console.messages import ShowSetupStep
from console.screens.base import ConsoleScreen
from console.settings import SettingsError

_log = logging.getLogger(__name__)
PREVIEW_PERIOD_S = 0.5  # <= 2 Hz: a 4K frame and a half-block repaint are not free over SSH


class HSVField(Input):
    """An integer HSV bound; up/down change it by 1, page up/down by 10, clamped to its range."""

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("up", "nudge(1)", "+1", show=False, id="hsv.up"),
        Binding("down", "nudge(-1)", "-1", show=False, id="hsv.down"),
        Binding("pageup", "nudge(10)", "+10", show=False, id="hsv.pageup"),
        Binding("pagedown", "nudge(-10)", "-10", show=False, id="hsv.pagedown"),
    ]

    def __init__(self, key: str, value: int, high: int):
        super().__init__(str(value), id=f"hsv-{key}", type="integer", compact=True)
        self.key, self.high = key, high

    def action_nudge(self, delta: int) -> None:
        try:
            v = int(self.value or 0)
        except ValueError:
            v = 0
        self.value = str(max(0, min(self.high, v + delta)))
        self.post_message(Input.Submitted(self, self.value))


class CameraScreen(ConsoleScreen):
    class PreviewReady(Message):
        """The preview worker grabbed a frame (``preview``) or failed (``error``)."""

        def __init__(self, preview: Preview | None, error: Exception | None = None,
                     drawn: tuple[HalfBlocks, HalfBlocks] | None = None) -> None:
            super().__init__()
            self.preview, self.error = preview, error
            self.drawn = drawn  # the frame and the mask drawn for their images (in the worker)

    class Calibrated(Message):
        """The calibration worker finished; ``error`` is None when it succeeded."""

        def __init__(self, error: Exception | None = None) -> None:
            super().__init__()
            self.error = error

    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "back", "Back", id="camera.back"),
        Binding("ctrl+t", "auto_calibrate", "Auto-calibrate", id="camera.auto"),
        Binding("ctrl+r", "capture_reference", "Capture 100%", id="camera.reference"),
        Binding("ctrl+o", "next_region_method", "Region: rect/poly/ArUco", id="camera.region_method"),
        Binding("ctrl+l", "use_markers", "Use markers", id="camera.use_markers"),
        Binding("ctrl+n", "next", "Next: grasp", id="camera.next"),
    ]

    def compose(self) -> ComposeResult:
        bench = self.controller.calibration
        yield TitleBar("New session · 2/4 Camera & HSV")
        yield Label("starting the camera…", id="camera-status", classes="status-line")
        yield Label("", id="preview-warning", classes="warn-text")
        with Horizontal(id="camera-images"):
            yield HalfBlockImage(id="frame-image")
            yield HalfBlockImage(id="mask-image")
        with Vertical(id="camera-controls"):
            with Horizontal(classes="row hsv-row"):
                for key, high in HSV_FIELDS:
                    yield Label(key)
                    yield HSVField(key, bench.hsv_ranges()[key], high)
            with Horizontal(classes="row hsv-row"):
                yield Label("table region")
                yield Select([(label, method) for method, label in REGION_METHODS], id="region-method",
                             value=bench.region_method, allow_blank=False, compact=True)
            with ContentSwitcher(initial=f"region-{bench.region_method}", id="region-editors"):
                yield Input(" ".join(str(v) for v in bench.region_box()), id="region-rectangle",
                            compact=True)
                yield CornerEditor(bench.corner_text(), id="region-polygon")
                yield Label(bench.markers_text(), id="region-aruco")
            yield Static("", id="calibration-info")
            yield Label("", id="camera-warning", classes="warn-text")
            with Horizontal(classes="buttons"):
                yield Button("Auto-calibrate (garment flat)", id="auto", variant="primary", compact=True)
                yield Button("Capture 100 % reference", id="reference", compact=True)
                yield Button("Next: grasp", id="next", variant="success", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        self._preview_busy = False
        self._last_preview_error = ""
        self._show_calibration()
        self.set_interval(PREVIEW_PERIOD_S, self._tick)
        self._tick()

    # -- preview, at most 2 Hz --------------------------------------------------------------------
    def _tick(self) -> None:
        if self._preview_busy or self.lab.robot_busy:
            return  # never grab while the session loop owns the camera
        if not self.is_current:
            return  # under the Grasp and Safety steps: a preview nobody sees costs the arm's CPU
        self._preview_busy = True
        self._grab_preview(self.query_one("#frame-image", HalfBlockImage).box,
                           self.query_one("#mask-image", HalfBlockImage).box)

    @work(thread=True, exclusive=True, group="camera", exit_on_error=False)
    def _grab_preview(self, frame_box: tuple[int, int], mask_box: tuple[int, int]) -> None:
        # Shrinking a camera frame and drawing its half blocks take tens of milliseconds each: here,
        # not on the event loop (on a loaded machine that work, twice a second, kept it from ever idling)
        try:
            preview = self.controller.calibration.preview()
            drawn = (half_blocks(preview.frame, frame_box), half_blocks(preview.overlay, mask_box))
            self.post_message(self.PreviewReady(preview, drawn=drawn))
        except Exception as exc:  # CameraError and a bad calibration alike: show it, keep trying
            if str(exc) != self._last_preview_error:  # logged once, not twice a second
                _log.warning("camera preview failed", exc_info=True)
            self._last_preview_error = str(exc)
            self.post_message(self.PreviewReady(None, exc))
            return
        self._last_preview_error = ""

    @on(PreviewReady)
    def _show_preview(self, message: PreviewReady) -> None:
        self._preview_busy = False
        preview = message.preview
        if preview is None:
            self.query_one("#camera-status", Label).update(f"camera: {message.error}")
            return
        self.query_one("#frame-image", HalfBlockImage).set_frame(preview.frame, message.drawn[0])
        self.query_one("#mask-image", HalfBlockImage).set_frame(preview.overlay, message.drawn[1])
        cov = "n/a (no 100 % reference yet)" if preview.coverage is None else f"{preview.coverage:.1%}"
        self.query_one("#camera-status", Label).update(f"{self.controller.camera_label} · coverage now {cov}")
        self.query_one("#preview-warning", Label).update("  ".join(preview.warnings))
        self._show_region()

    # -- the table region -------------------------------------------------------------------------
    def _show_region(self) -> None:
        bench = self.controller.calibration
        method = self.query_one("#region-method", Select)
        if method.value != bench.region_method and not method.has_focus:
            method.value = bench.region_method  # the first frame's default region chose it
        self.query_one("#region-editors", ContentSwitcher).current = f"region-{bench.region_method}"
        box = self.query_one("#region-rectangle", Input)
        if not box.has_focus:
            box.value = " ".join(str(v) for v in bench.region_box())
        self.query_one("#region-polygon", CornerEditor).update(bench.corner_text())
        self.query_one("#region-aruco", Label).update(bench.markers_text())

    @on(Select.Changed, "#region-method")
    def _method_chosen(self, event: Select.Changed) -> None:
        self._set_method(str(event.value))

    def action_next_region_method(self) -> None:
        methods = [m for m, _ in REGION_METHODS]
        bench = self.controller.calibration
        self._set_method(methods[(methods.index(bench.region_method) + 1) % len(methods)])
        editor = self.query_one(f"#region-{bench.region_method}")
        if editor.can_focus:
            editor.focus()

    def _set_method(self, method: str) -> None:
        bench = self.controller.calibration
        if method == bench.region_method:
            return
        bench.set_region_method(method)
        self.query_one("#region-method", Select).value = method
        self._show_region()

    @on(CornerEditor.Command)
    def _corner_command(self, command: CornerEditor.Command) -> None:
        bench = self.controller.calibration
        edits = {"select": lambda: bench.select_corner(command.dx),
                 "move": lambda: bench.move_corner(command.dx, command.dy, fine=command.fine),
                 "add": bench.add_corner}
        self._edit_region(edits.get(command.action, bench.remove_corner))

    def action_use_markers(self) -> None:
        bench = self.controller.calibration
        if bench.region_method != "aruco":
            self._set_method("aruco")
            return
        self._edit_region(bench.use_markers, "table region: the four markers' centres")

    def _edit_region(self, edit: Callable[[], object], done: str = "") -> None:
        """One edit of the table region; a refused one says why on the warning line and changes nothing."""
        warning = self.query_one("#camera-warning", Label)
        try:
            edit()
        except SettingsError as exc:
            warning.update(str(exc))
            return
        warning.update(done)
        self._region_changed()

    def _region_changed(self) -> None:
        self._show_region()
        self.query_one("#calibration-info", Static).update(self.controller.calibration.summary().text)
        self._tick()  # draw the new region now, not at the next tick

    # -- calibration ------------------------------------------------------------------------------
    def _show_calibration(self) -> None:
        bench = self.controller.calibration
        info = bench.summary()
        self.query_one("#calibration-info", Static).update(info.text)
        self.query_one("#camera-warning", Label).update(info.warning)
        for key, _ in HSV_FIELDS:
            self.query_one(f"#hsv-{key}", HSVField).value = str(bench.hsv_ranges()[key])

    @on(Input.Submitted)
    def _typed(self, event: Input.Submitted) -> None:
        bench = self.controller.calibration
        try:
            if event.input.id == "region-rectangle":
                bench.set_region_box(event.value)
            elif isinstance(event.input, HSVField):
                bench.set_hsv(event.input.key, event.value)
        except SettingsError as exc:
            self.query_one("#camera-warning", Label).update(str(exc))
            return
        self.query_one("#calibration-info", Static).update(bench.summary().text)

    @on(Button.Pressed, "#auto")
    def action_auto_calibrate(self) -> None:
        self.query_one("#camera-status", Label).update("auto-calibrating from the flat garment…")
        self._calibrate("auto")

    @on(Button.Pressed, "#reference")
    def action_capture_reference(self) -> None:
        self.query_one("#camera-status", Label).update("capturing the 100 % reference…")
        self._calibrate("reference")

    @work(thread=True, exclusive=True, group="calibration", exit_on_error=False)
    def _calibrate(self, what: str) -> None:
        bench = self.controller.calibration
        try:
            bench.auto_calibrate() if what == "auto" else bench.capture_reference()
        except Exception as exc:
            _log.exception("calibration (%s) failed", what)
            self.post_message(self.Calibrated(exc))
            return
        self.post_message(self.Calibrated())

    @on(Calibrated)
    def _calibrated(self, message: Calibrated) -> None:
        if message.error is not None:
            self.query_one("#camera-warning", Label).update(f"calibration failed: {message.error}")
            return
        self._show_calibration()
        self.query_one("#camera-status", Label).update("calibrated")

    # -- navigation -------------------------------------------------------------------------------
    @on(Button.Pressed, "#next")
    def action_next(self) -> None:
        problem = self.controller.calibration.problem()
        if problem:
            self.query_one("#camera-warning", Label).update(problem)
            return
        self.post_message(ShowSetupStep("grasp"))

    def action_back(self) -> None:
        self.app.pop_screen()
