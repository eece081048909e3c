"""Garment: name, category, training or test role, and the grasp point, with guidance per category.
Also the session's learning settings (algorithm, prior, trial cap, EI threshold, execution stop rule)."""

from __future__ import annotations

from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, VerticalScroll
from textual.widgets import Button, Footer, Input, Label, RadioButton, RadioSet, Select, Static

from console.components.title import TitleBar
from console.guidance import CATEGORIES, GRASP_POINTS, GUIDANCE, grasp_label
from console.messages import ShowSetupStep
from console.screens.base import ConsoleScreen
from console.settings import GarmentChoice, SessionSettings, SettingsError
from core.names import ALGORITHMS, PRIOR_KINDS


class GarmentScreen(ConsoleScreen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "back", "Back", id="garment.back"),
        Binding("ctrl+n", "next", "Next: camera", id="garment.next"),
    ]

    def compose(self) -> ComposeResult:
        controller = self.controller
        defaults = controller.settings
        yield TitleBar("New session · 1/3 Garment")
        with VerticalScroll(id="garment-form"):
            library = controller.garment_library()
            if library:
                with Horizontal(classes="row"):
                    yield Label("twin garment", classes="field-label")
                    yield Select([(g.name, g.name) for g in library], id="library", allow_blank=True,
                                 prompt="pick from the twin's library", compact=True)
            with Horizontal(classes="row"):
                yield Label("name", classes="field-label")
                yield Input(placeholder="e.g. blue-towel-3", id="name", compact=True)
            with Horizontal(classes="row"):
                yield Label("category", classes="field-label")
                yield Select([(c, c) for c in CATEGORIES], id="category", value="towel", allow_blank=False,
                             compact=True)
            with Horizontal(classes="row"):
                yield Label("role", classes="field-label")
                with RadioSet(id="role", compact=True):
                    yield RadioButton("training", value=True, id="role-train")
                    yield RadioButton("test", id="role-test")
            with Horizontal(classes="row"):
                yield Label("grasp point", classes="field-label")
                yield Select([(grasp_label(p), p) for p in GRASP_POINTS["towel"]], id="grasp",
                             allow_blank=False, compact=True)
            yield Static(GUIDANCE["towel"], id="grasp-guidance")
            yield Label("Learning settings", classes="hint")
            with Horizontal(classes="row"):
                yield Label("algorithm", classes="field-label")
                yield Select([(a, a) for a in ALGORITHMS], id="algorithm",
                             value=defaults.algorithm, allow_blank=False, compact=True)
                yield Label("prior", classes="field-label")
                yield Select([(p, p) for p in PRIOR_KINDS], id="prior",
                             value=defaults.prior, allow_blank=False, compact=True)
            with Horizontal(classes="row"):
                yield Label("trial cap", classes="field-label")
                yield Input(str(defaults.max_trials), id="max-trials", type="integer", compact=True)
                yield Label("EI threshold %", classes="field-label")
                yield Input(f"{defaults.ei_threshold * 100:g}", id="ei-threshold", type="number",
                            compact=True)
            with Horizontal(classes="row"):
                yield Label("exec stop rule", classes="field-label")
                yield Select([(r, r) for r in controller.execution_rules()], id="exec-rule",
                             value=defaults.execution_rule, allow_blank=False, compact=True)
                yield Label("seed", classes="field-label")
                yield Input(str(defaults.seed), id="seed", type="integer", compact=True)
        yield Label("", id="garment-error", classes="form-error")
        with Horizontal(classes="buttons"):
            yield Button("Next: camera", id="next", variant="primary", compact=True)
            yield Button("Back", id="back", compact=True)
        yield Footer()

    @on(Select.Changed, "#library")
    def _library_picked(self, event: Select.Changed) -> None:
        if event.value is Select.BLANK:
            return
        self._apply_spec(next(g for g in self.controller.garment_library() if g.name == event.value))

    @on(Input.Changed, "#name")
    def _name_typed(self, event: Input.Changed) -> None:
        spec = next((g for g in self.controller.garment_library() if g.name == event.value.strip()), None)
        if spec is not None and spec is not getattr(self, "_picked", None):
            self._apply_spec(spec)  # a twin garment typed by name: its category, role and grasp points

    def _apply_spec(self, spec) -> None:
        self._picked = spec
        name = self.query_one("#name", Input)
        if name.value != spec.name:
            name.value = spec.name
        self.query_one("#category", Select).value = spec.category
        self.query_one("#role-test" if spec.role == "test" else "#role-train", RadioButton).value = True
        self._set_grasp_options(tuple(spec.grasp_points), spec.default_grasp)

    @on(Select.Changed, "#category")
    def _category_changed(self, event: Select.Changed) -> None:
        category = str(event.value)
        spec = getattr(self, "_picked", None)
        if spec is not None and spec.category == category:
            points, default = tuple(spec.grasp_points), spec.default_grasp  # the twin garment's own points
        else:
            points, default = GRASP_POINTS[category], GRASP_POINTS[category][0]
        self._set_grasp_options(points, default)
        self.query_one("#grasp-guidance", Static).update(GUIDANCE[category])

    def _set_grasp_options(self, points: tuple[str, ...], default: str) -> None:
        grasp = self.query_one("#grasp", Select)
        grasp.set_options([(grasp_label(p), p) for p in points])
        grasp.value = default if default in points else points[0]

    def read_form(self) -> tuple[GarmentChoice, SessionSettings]:
        """The garment and settings as entered; raises SettingsError naming the bad field."""
        name = self.query_one("#name", Input).value.strip()
        if not name:
            raise SettingsError("name: give the garment a name (or pick one from the twin's library)")
        role = "test" if self.query_one("#role-test", RadioButton).value else "train"
        garment = GarmentChoice(name=name, category=str(self.query_one("#category", Select).value),
                                role=role, grasp_point=str(self.query_one("#grasp", Select).value))
        settings = SessionSettings.parse(
            algorithm=str(self.query_one("#algorithm", Select).value),
            prior=str(self.query_one("#prior", Select).value),
            max_trials=self.query_one("#max-trials", Input).value,
            ei_threshold_pct=self.query_one("#ei-threshold", Input).value,
            execution_rule=str(self.query_one("#exec-rule", Select).value),
            seed=self.query_one("#seed", Input).value,
        )
        return garment, settings

    @on(Button.Pressed, "#next")
    def action_next(self) -> None:
        try:
            garment, settings = self.read_form()
            self.controller.choose_garment(garment, settings)
        except SettingsError as exc:
            self.query_one("#garment-error", Label).update(str(exc))
            return
        self.query_one("#garment-error", Label).update("")
        self.post_message(ShowSetupStep("camera"))

    @on(Button.Pressed, "#back")
    def action_back(self) -> None:
        self.app.pop_screen()
