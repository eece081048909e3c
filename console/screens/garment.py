"""Garment: name, category, training or test role, and the grasp point, with guidance per category.
Also the session's protocol -- from the role unless the operator chooses the other, said in words --
and every learning setting of ``console.settings.FIELDS`` (the CLI's options, the same checks)."""

from __future__ import annotations

from typing import ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, VerticalScroll
from textual.widgets import Button, Footer, Input, Label, RadioButton, RadioSet, Select, Static

from console.components.title import TitleBar
from console.guidance import GUIDANCE, grasp_label
from console.messages import ShowSetupStep
from console.screens.base import ConsoleScreen
from console.settings import BY_KEY, GarmentChoice, SessionSettings, SettingsError
from core.vocabulary import (
    ALGORITHMS,
    CATEGORIES,
    EXECUTION_RULES,
    GRASP_POINTS,
    NO_EXECUTION,
    PRIOR_KINDS,
    PRIOR_STD_MODES,
    PROTOCOL_TEXT,
    PROTOCOLS,
)

# The learning settings as form rows, by SessionSettings attribute; a tuple of choices makes a Select.
SETTING_ROWS: tuple[tuple[tuple[str, tuple[str, ...] | None], ...], ...] = (
    (("algorithm", ALGORITHMS), ("dims", ("7", "9"))),
    (("prior", PRIOR_KINDS), ("prior_std", PRIOR_STD_MODES)),
    (("mab_trials", None), ("ei_threshold_pct", None)),
    (("cem_samples", None), ("cem_elites", None)),
    (("cem_iterations", None), ("cem_repeats", None)),
    (("baseline_trials", None), ("baseline_repeats", None)),
    (("execution_rule", (*EXECUTION_RULES, NO_EXECUTION)), ("execution_threshold", None)),
    (("execution_budget", None), ("model_trials", None)),
    (("seed", None),),
)
# Ids the form had before it held every setting (tests and the operator's muscle memory use them).
_IDS = {"mab_trials": "max-trials", "ei_threshold_pct": "ei-threshold", "execution_rule": "exec-rule"}
# What a training run fixes: shown, not editable, while the protocol is "train".
_TRAINING_FIXED = {"algorithm": "mab", "ei_threshold_pct": "off", "execution_rule": NO_EXECUTION}


def field_id(key: str) -> str:
    return _IDS.get(key, key.replace("_", "-"))


def _shown(defaults: SessionSettings, key: str) -> str:
    value = getattr(defaults, key)
    if value is None:  # the protocol's default, as the test protocol has it
        value = {"algorithm": "mab+cem", "ei_threshold_pct": 1.5, "execution_rule": "zscore"}.get(key, "")
    return f"{value:g}" if isinstance(value, float) else str(value)


class GarmentScreen(ConsoleScreen):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("escape", "back", "Back", id="garment.back"),
        Binding("ctrl+n", "next", "Next: camera", id="garment.next"),
    ]

    def compose(self) -> ComposeResult:
        controller = self.controller
        defaults = controller.settings
        yield TitleBar("New session · 1/4 Garment")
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
            yield Label("Learning settings (blank: the protocol's default)", classes="hint")
            with Horizontal(classes="row"):
                yield Label("protocol", classes="field-label")
                yield Select([(p, p) for p in PROTOCOLS], id="protocol", value="train", allow_blank=False,
                             compact=True)
            yield Static("", id="protocol-text")
            for row in SETTING_ROWS:
                with Horizontal(classes="row"):
                    for key, choices in row:
                        yield Label(BY_KEY[key].label, classes="field-label")
                        value = _shown(defaults, key)
                        if choices is None:
                            yield Input(value, id=field_id(key), compact=True, tooltip=BY_KEY[key].help)
                        else:
                            yield Select([(c, c) for c in choices], id=field_id(key), allow_blank=False,
                                         value=value if value in choices else choices[0], compact=True,
                                         tooltip=BY_KEY[key].help)
        yield Label("", id="garment-error", classes="form-error")
        with Horizontal(classes="buttons"):
            yield Button("Next: camera", id="next", variant="primary", compact=True)
            yield Button("Back", id="back", compact=True)
        yield Footer()

    def on_mount(self) -> None:
        self._protocol_chosen = False
        self._follow_role()

    # -- the protocol follows the role unless the operator picks the other one ---------------------
    def _role(self) -> str:
        return "test" if self.query_one("#role-test", RadioButton).value else "train"

    @on(RadioSet.Changed, "#role")
    def _role_changed(self) -> None:
        self._follow_role()

    def _follow_role(self) -> None:
        if not self._protocol_chosen:
            self.query_one("#protocol", Select).value = self._role()
        self._show_protocol()

    @on(Select.Changed, "#protocol")
    def _protocol_changed(self) -> None:
        self._protocol_chosen = self.query_one("#protocol", Select).value != self._role()
        self._show_protocol()

    def _show_protocol(self) -> None:
        protocol = str(self.query_one("#protocol", Select).value)
        how = "chosen" if protocol != self._role() else "from the garment's role"
        text = f"[b]{protocol}[/b] ({how}): {PROTOCOL_TEXT[protocol]}"
        self.query_one("#protocol-text", Static).update(text)
        training = protocol == "train"
        for key, fixed in _TRAINING_FIXED.items():
            widget = self.query_one(f"#{field_id(key)}")
            if training:
                widget.value = fixed
            elif str(widget.value) == fixed:  # back from a training run: the test protocol's default
                widget.value = _shown(SessionSettings(), key)
            widget.disabled = training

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
        self._protocol_chosen = False  # a garment picked: its role's protocol, until chosen otherwise
        self._follow_role()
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
        garment = GarmentChoice(name=name, category=str(self.query_one("#category", Select).value),
                                role=self._role(), grasp_point=str(self.query_one("#grasp", Select).value))
        raw = {"protocol": str(self.query_one("#protocol", Select).value)}
        for row in SETTING_ROWS:
            for key, _ in row:
                raw[key] = str(self.query_one(f"#{field_id(key)}").value)
        return garment, SessionSettings.parse(raw)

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
