"""What the operator chooses before a session starts: the garment and the learning settings -- one
table of every setting the paper varies, parsed the same way from the command line (``flinglab run``)
and from the console's new-session form, each error naming the option or field it came from, and
turned into the stored ``core.runner.SessionConfig``.

The protocol (``core.vocabulary.PROTOCOLS``) defaults to the garment's role: a training garment runs
the paper's training protocol (MAB only, exactly N_train = 50 trials, EI stop off, no CEM, no
execution), a test garment the learning run.  Settings left blank take the protocol's defaults; one
that the training protocol does not run (another algorithm, an EI threshold, an execution rule) is
refused, saying to choose the test protocol for it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

from core.vocabulary import (
    ALGORITHMS,
    EXECUTION_RULES,
    N_TRAIN,
    NO_EXECUTION,
    PRIOR_KINDS,
    PRIOR_STD_MODES,
    PROTOCOLS,
)


class SettingsError(ValueError):
    """An operator entry is invalid; the message names the field (or option) and the value."""


@dataclass(frozen=True)
class GarmentChoice:
    name: str
    category: str
    role: str  # core.vocabulary.GARMENT_ROLES
    grasp_point: str


def _choice(options: tuple[str, ...]) -> Callable[[str], str]:
    def parse(raw: str) -> str:
        if raw not in options:
            raise ValueError(f"{raw!r} is not one of {', '.join(options)}")
        return raw
    return parse


def _whole(least: int) -> Callable[[str], int]:
    def parse(raw: str) -> int:
        try:
            value = int(raw)
        except ValueError:
            raise ValueError(f"{raw!r} is not a whole number") from None
        if value < least:
            raise ValueError(f"must be at least {least}, got {value}")
        return value
    return parse


def _number(raw: str) -> float:
    try:
        value = float(raw)
    except ValueError:
        raise ValueError(f"{raw!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{raw!r} is not a finite number")
    return value


def _ei_percent(raw: str) -> float:
    """EI threshold in % coverage; 0 or 'off' turns the EI stop off (EI is never below 0)."""
    if raw.strip().lower() == "off":
        return 0.0
    value = _number(raw)
    if not 0 <= value < 100:
        raise ValueError(f"must be between 0 (off) and 100 %, got {value:g}")
    return value


def _seed(raw: str) -> int:
    try:
        return int(raw)
    except ValueError:
        raise ValueError(f"{raw!r} is not a whole number") from None


@dataclass(frozen=True)
class SettingField:
    key: str  # SessionSettings attribute
    flag: str  # command-line option
    label: str  # form field
    parse: Callable[[str], Any]
    help: str


FIELDS: tuple[SettingField, ...] = (
    SettingField("protocol", "--protocol", "protocol", _choice(PROTOCOLS),
                 "train: the paper's training run (MAB only, exactly N_train trials, no EI stop, CEM or "
                 "execution); test: the learning run (default: the garment's role)"),
    SettingField("algorithm", "--algorithm", "algorithm", _choice(ALGORITHMS),
                 "learning algorithm (default: mab+cem; a training run is mab)"),
    SettingField("dims", "--dims", "space", lambda raw: int(_choice(("7", "9"))(raw)),
                 "parameter space: 7 (the paper's) or 9 (the two accelerations learnable, Fig. 5) "
                 "(default: 7)"),
    SettingField("prior", "--prior", "prior", _choice(PRIOR_KINDS),
                 "bandit prior: uninformed N(0.5, 1), all training garments, or the garment's category "
                 "(default: uninformed)"),
    SettingField("prior_std", "--prior-std", "prior std", _choice(PRIOR_STD_MODES),
                 "informed prior's std: between (spread of the training garments' arm means) or pooled "
                 "(std of all their trials, the paper's literal wording) (default: between)"),
    SettingField("mab_trials", "--mab-trials", "MAB trials", _whole(1),
                 f"MAB trial cap; a training run makes exactly this many (default: {N_TRAIN})"),
    SettingField("ei_threshold_pct", "--ei-threshold", "EI threshold %", _ei_percent,
                 "MAB stops when max EI falls below this, in % coverage; 'off' or 0: no EI stop, a "
                 "fixed-length MAB (default: 1.5; off in a training run)"),
    SettingField("cem_samples", "--cem-samples", "CEM samples", _whole(1),
                 "CEM samples per iteration (default: 5)"),
    SettingField("cem_elites", "--cem-elites", "CEM elites", _whole(1),
                 "CEM elites per iteration (default: 3)"),
    SettingField("cem_iterations", "--cem-iterations", "CEM iterations", _whole(1),
                 "CEM iterations of the refinement (default: 2)"),
    SettingField("cem_repeats", "--cem-repeats", "CEM repeats", _whole(1),
                 "trials per CEM candidate in the refinement, averaged (default: 3)"),
    SettingField("baseline_trials", "--baseline-trials", "baseline trials", _whole(1),
                 "trial budget of the random, cem and bo baselines (default: 210)"),
    SettingField("baseline_repeats", "--baseline-repeats", "baseline repeats", _whole(1),
                 "trials per action of the cem and bo baselines, 1 = without repetition; random never "
                 "repeats (default: 3)"),
    SettingField("execution_rule", "--execution-rule", "execution rule",
                 _choice((*EXECUTION_RULES, NO_EXECUTION)),
                 "execution-time stop rule; none: no execution phase (default: zscore; none in a training "
                 "run)"),
    SettingField("execution_threshold", "--execution-threshold", "exec threshold", _number,
                 "the rule's threshold: z for zscore, EI in % coverage for one_step_ei and budget_ei "
                 "(default: 1 for each)"),
    SettingField("execution_budget", "--execution-budget", "exec budget", _whole(1),
                 "most flings of one execution episode (default: 10)"),
    SettingField("model_trials", "--model-trials", "model flings", _whole(1),
                 "flings of CEM's final action that estimate its coverage distribution before execution "
                 "(default: 3)"),
    SettingField("seed", "--seed", "seed", _seed,
                 "seed of the learner's random draws and of the twin's garment (default: 0)"),
)
BY_KEY = {f.key: f for f in FIELDS}


@dataclass(frozen=True)
class SessionSettings:
    """The operator's settings; None = the protocol's default (``resolved`` fills them in)."""

    protocol: str | None = None
    algorithm: str | None = None
    dims: int = 7
    prior: str = "uninformed"
    prior_std: str = "between"
    mab_trials: int = N_TRAIN
    ei_threshold_pct: float | None = None  # 0 = off
    cem_samples: int = 5
    cem_elites: int = 3
    cem_iterations: int = 2
    cem_repeats: int = 3
    baseline_trials: int = 210
    baseline_repeats: int = 3
    execution_rule: str | None = None
    execution_threshold: float | None = None
    execution_budget: int = 10
    model_trials: int = 3
    seed: int = 0

    @classmethod
    def parse(cls, raw: Mapping[str, str | None], *, names: str = "label") -> SessionSettings:
        """From text entries keyed by ``SessionSettings`` attribute; blank or None = default.  Errors
        name the entry by its form label (``names="label"``) or its option (``names="flag"``)."""
        unknown = sorted(set(raw) - set(BY_KEY))
        if unknown:
            raise SettingsError(f"unknown setting(s): {', '.join(unknown)}")
        values: dict[str, Any] = {}
        for key, text in raw.items():
            if text is None or not str(text).strip():
                continue
            spec = BY_KEY[key]
            try:
                values[key] = spec.parse(str(text).strip())
            except ValueError as exc:
                raise SettingsError(f"{getattr(spec, names)}: {exc}") from None
        settings = cls(**values)
        settings.check(names=names)
        return settings

    def check(self, *, names: str = "label") -> None:
        """Cross-field checks, before anything moves."""
        def name(key: str) -> str:
            return getattr(BY_KEY[key], names)

        thr, rule = self.execution_threshold, self.execution_rule
        if thr is not None and rule not in (None, "zscore") and thr < 0:
            raise SettingsError(f"{name('execution_threshold')}: the EI threshold of {rule} must be >= 0 %, "
                                f"got {thr:g}")
        if thr is not None and rule == NO_EXECUTION:
            raise SettingsError(f"{name('execution_threshold')}: there is no execution (rule none)")
        if self.cem_elites > self.cem_samples:
            raise SettingsError(f"{name('cem_elites')}: {self.cem_elites} elites cannot exceed "
                                f"{self.cem_samples} samples")
        if self.protocol == "train":
            self._check_training(name)

    def _check_training(self, name: Callable[[str], str]) -> None:
        hint = "; a training run is MAB only (choose protocol test for it)"
        if self.algorithm not in (None, "mab"):
            raise SettingsError(f"{name('algorithm')}: {self.algorithm!r}{hint}")
        if self.ei_threshold_pct not in (None, 0.0):
            raise SettingsError(f"{name('ei_threshold_pct')}: {self.ei_threshold_pct:g} %; a training run "
                                "has no EI stop (choose protocol test for it)")
        if self.execution_rule not in (None, NO_EXECUTION):
            raise SettingsError(f"{name('execution_rule')}: {self.execution_rule!r}; a training run has no "
                                "execution (choose protocol test for it)")

    def resolved(self, role: str, *, names: str = "label") -> SessionSettings:
        """Every default filled in for a garment of ``role`` (the protocol defaults to it)."""
        protocol = self.protocol or role
        out = _replace(self, protocol=protocol)
        out.check(names=names)
        if protocol == "train":
            return _replace(out, algorithm="mab", ei_threshold_pct=0.0, execution_rule=NO_EXECUTION)
        return _replace(out, algorithm=out.algorithm or "mab+cem",
                        ei_threshold_pct=1.5 if out.ei_threshold_pct is None else out.ei_threshold_pct,
                        execution_rule=out.execution_rule or "zscore")

    def execution(self) -> dict | None:
        """The ``SessionConfig.execution`` mapping of resolved settings."""
        if self.execution_rule == NO_EXECUTION:
            return None
        ex: dict[str, Any] = {"rule": self.execution_rule, "budget": self.execution_budget}
        if self.execution_threshold is not None:
            if self.execution_rule == "zscore":
                ex["z"] = self.execution_threshold
            else:
                ex["threshold"] = self.execution_threshold / 100.0
        return ex

    def summary(self) -> str:
        """One line for the screens: the protocol and what it runs."""
        ei = "off" if not self.ei_threshold_pct else f"< {self.ei_threshold_pct:g}%"
        return (f"{self.protocol or '?'} protocol · {self.algorithm}, {self.dims}-D, prior {self.prior}"
                f"{'' if self.prior == 'uninformed' else f' ({self.prior_std})'}, MAB {self.mab_trials}, "
                f"EI {ei} · execution {self.execution_rule} · seed {self.seed}")


def _replace(s: SessionSettings, **changes: Any) -> SessionSettings:
    return SessionSettings(**{**{f.name: getattr(s, f.name) for f in fields(s)}, **changes})


def to_config(settings: SessionSettings, prior: Any = None, overrides: Mapping | None = None):
    """The ``core.runner.SessionConfig`` of resolved settings (``prior``: an informed
    ``core.bandit.ArmPrior``, or None); ``overrides`` patch its plain data (tests, benchmarks)."""
    from core.bandit import TrainingStopRule
    from core.cem import CEMConfig
    from core.params import ParamSpace
    from core.runner import SessionConfig

    s = settings
    ei = s.ei_threshold_pct / 100.0 if s.ei_threshold_pct else None
    try:
        config = SessionConfig(
            space=ParamSpace.paper(s.dims), algorithm=s.algorithm, protocol=s.protocol, prior=prior,
            stop=TrainingStopRule(ei_threshold=ei, max_trials=s.mab_trials),
            cem=CEMConfig(samples=s.cem_samples, elites=s.cem_elites, iterations=s.cem_iterations),
            cem_repeats=s.cem_repeats, baseline_repeats=s.baseline_repeats, baseline_trials=s.baseline_trials,
            execution=s.execution(), model_trials=s.model_trials, seed=s.seed)
        if overrides:
            d = config.to_dict()
            _deep_update(d, dict(overrides))
            config = SessionConfig.from_dict(d)
    except (ValueError, TypeError) as exc:
        raise SettingsError(f"session settings: {exc}") from exc
    return config


def _deep_update(d: dict, overrides: Mapping) -> None:
    for k, v in overrides.items():
        if isinstance(v, Mapping) and isinstance(d.get(k), dict):
            _deep_update(d[k], v)
        else:
            d[k] = v
