"""What the operator chooses before a session starts: the garment and the learning settings, checked
field by field so a bad entry names the field and the value (the Garment screen and the CLI share it)."""

from __future__ import annotations

from dataclasses import dataclass

from core.names import ALGORITHMS, PRIOR_KINDS
from core.stopping import RULES

EXECUTION_RULES = tuple(RULES)


class SettingsError(ValueError):
    """An operator entry is invalid; the message names the field and the value."""


@dataclass(frozen=True)
class GarmentChoice:
    name: str
    category: str
    role: str  # "train" | "test"
    grasp_point: str


@dataclass(frozen=True)
class SessionSettings:
    algorithm: str = "mab+cem"
    prior: str = "uninformed"
    max_trials: int = 50
    ei_threshold: float = 0.015
    execution_rule: str = "zscore"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise SettingsError(f"algorithm: {self.algorithm!r} is not one of {', '.join(ALGORITHMS)}")
        if self.prior not in PRIOR_KINDS:
            raise SettingsError(f"prior: {self.prior!r} is not one of {', '.join(PRIOR_KINDS)}")
        if self.max_trials < 1:
            raise SettingsError(f"trial cap: must be at least 1, got {self.max_trials}")
        if not 0 < self.ei_threshold < 1:
            raise SettingsError(f"EI threshold: must be between 0 and 100 %, got {self.ei_threshold * 100:g}")
        if self.execution_rule not in EXECUTION_RULES:
            raise SettingsError(f"execution stop rule: {self.execution_rule!r} is not one of "
                                f"{', '.join(EXECUTION_RULES)}")

    @classmethod
    def parse(cls, *, algorithm: str, prior: str, max_trials: str, ei_threshold_pct: str, execution_rule: str,
              seed: str) -> SessionSettings:
        """The settings as typed into the form (text fields; the EI threshold in percent)."""
        try:
            cap = int(max_trials)
        except ValueError:
            raise SettingsError(f"trial cap: {max_trials!r} is not a whole number") from None
        try:
            thr = float(ei_threshold_pct)
        except ValueError:
            raise SettingsError(f"EI threshold: {ei_threshold_pct!r} is not a number") from None
        try:
            seed_v = int(seed)
        except ValueError:
            raise SettingsError(f"seed: {seed!r} is not a whole number") from None
        return cls(algorithm, prior, cap, thr / 100.0, execution_rule, seed_v)
