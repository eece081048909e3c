"""The fling parameter space, its validation, and the bandit grid.

Paper, section "Fling Parameterization" and "Experiments": seven learnable parameters
``(v23_max, v34_max, p3_y, p3_z, theta, v_theta, a_theta)`` with the ranges given in the
experiments section; the 9-D variant adds ``a23_max`` and ``a34_max``.  The paper writes m/s for the
joint quantities; they are joint velocities, so rad/s here (docs/ARCHITECTURE.md).  ``theta`` keeps
the paper's unit, degrees; the robot layer converts.

Grid (paper, "Comparison of Learning Methods"): a uniform grid over v23_max, v34_max, p3_y and
p3_z, two cells per axis, with theta, v_theta and a_theta fixed at their range centres.  Here every
parameter has a cell count; an axis with one cell is "fixed at its centre" for the bandit and spans
its whole range inside a cell, which is what CEM refines within.  The paper leaves open the ranges of
the two 9-D accelerations; we use [10, 30] rad/s^2, centred on the 20 rad/s^2 that the fixed-limit
7-D fling uses (``robot.config.MotionConfig``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

Params = dict[str, float]
"""One fling action: parameter name -> value, in the units of its :class:`ParamRange`."""


class ParamError(ValueError):
    """A parameter value or a parameter-space configuration is invalid; the message names the field."""


@dataclass(frozen=True)
class ParamRange:
    name: str
    low: float
    high: float
    unit: str
    cells: int = 1

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ParamError(f"parameter name {self.name!r} is not an identifier")
        for bound in ("low", "high"):
            if not math.isfinite(getattr(self, bound)):
                raise ParamError(f"{self.name}: {bound} bound {getattr(self, bound)!r} is not finite")
        if not self.low < self.high:
            raise ParamError(f"{self.name}: inverted or empty range [{self.low}, {self.high}]")
        if not isinstance(self.cells, int) or self.cells < 1:
            raise ParamError(f"{self.name}: grid cells must be a whole number >= 1, got {self.cells!r}")

    @property
    def centre(self) -> float:
        return 0.5 * (self.low + self.high)

    @property
    def width(self) -> float:
        return self.high - self.low

    def cell_bounds(self, k: int) -> tuple[float, float]:
        step = self.width / self.cells
        return self.low + k * step, self.low + (k + 1) * step


PAPER_7D: tuple[ParamRange, ...] = (
    ParamRange("v23_max", 2.0, 3.0, "rad/s", cells=2),
    ParamRange("v34_max", 1.0, 3.0, "rad/s", cells=2),
    ParamRange("p3_y", 0.55, 0.70, "m", cells=2),
    ParamRange("p3_z", 0.40, 0.55, "m", cells=2),
    ParamRange("theta", -40.0, 20.0, "deg"),
    ParamRange("v_theta", -1.0, 1.0, "rad/s"),
    ParamRange("a_theta", -20.0, 20.0, "rad/s^2"),
)
ACCELERATIONS_9D: tuple[ParamRange, ...] = (
    ParamRange("a23_max", 10.0, 30.0, "rad/s^2"),
    ParamRange("a34_max", 10.0, 30.0, "rad/s^2"),
)


@dataclass(frozen=True)
class Arm:
    """One bandit action: a grid cell, its bounds per parameter, and its centre (the action itself)."""

    index: int
    cell: tuple[int, ...]
    bounds: dict[str, tuple[float, float]]

    @property
    def centre(self) -> Params:
        return {name: 0.5 * (lo + hi) for name, (lo, hi) in self.bounds.items()}

    def label(self, space: ParamSpace) -> str:
        """Short human label, e.g. ``v23- v34+ p3y- p3z+`` for the gridded axes (- = low cell)."""
        parts = []
        for r, k in zip(space.ranges, self.cell, strict=True):
            if r.cells == 1:
                continue
            mark = "-+"[k] if r.cells == 2 else str(k)
            parts.append(f"{r.name.replace('_max', '').replace('_', '')}{mark}")
        return " ".join(parts)


@dataclass(frozen=True)
class ParamSpace:
    """An ordered set of parameter ranges; the order is the order of vectors and of the grid."""

    ranges: tuple[ParamRange, ...] = PAPER_7D
    _by_name: dict[str, ParamRange] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        names = [r.name for r in self.ranges]
        if not names:
            raise ParamError("a parameter space needs at least one parameter")
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ParamError(f"duplicate parameter names: {', '.join(dupes)}")
        object.__setattr__(self, "_by_name", {r.name: r for r in self.ranges})

    # -- construction ---------------------------------------------------------------------------
    @classmethod
    def paper(cls, dims: int = 7, cells: int | Mapping[str, int] | None = None) -> ParamSpace:
        """The paper's 7-D space (or the 9-D variant), optionally with another grid resolution.

        ``cells`` is either one count for each of the four gridded axes or a mapping name -> count.
        """
        if dims not in (7, 9):
            raise ParamError(f"dims must be 7 or 9, got {dims!r}")
        ranges = PAPER_7D + (ACCELERATIONS_9D if dims == 9 else ())
        space = cls(ranges)
        if cells is None:
            return space
        if isinstance(cells, int):
            cells = {r.name: cells for r in PAPER_7D if r.cells > 1}
        return space.with_cells(cells)

    def with_cells(self, cells: Mapping[str, int]) -> ParamSpace:
        self._check_names(cells, what="grid")
        return ParamSpace(tuple(_replace(r, cells=cells.get(r.name, r.cells)) for r in self.ranges))

    # -- queries --------------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(r.name for r in self.ranges)

    @property
    def dims(self) -> int:
        return len(self.ranges)

    def __getitem__(self, name: str) -> ParamRange:
        try:
            return self._by_name[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}; known: {', '.join(self.names)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    @property
    def low(self) -> np.ndarray:
        return np.array([r.low for r in self.ranges])

    @property
    def high(self) -> np.ndarray:
        return np.array([r.high for r in self.ranges])

    def centre(self) -> Params:
        return {r.name: r.centre for r in self.ranges}

    def bounds(self) -> dict[str, tuple[float, float]]:
        return {r.name: (r.low, r.high) for r in self.ranges}

    # -- validation and conversion --------------------------------------------------------------
    def validate(self, params: Mapping[str, float], bounds: Mapping[str, tuple[float, float]] | None = None,
                 ) -> Params:
        """Return ``params`` as a complete, ordered dict of floats, or raise :class:`ParamError`.

        ``bounds`` narrows the allowed ranges (a grid cell); by default the space's own ranges.
        """
        self._check_names(params, what="parameter")
        missing = [n for n in self.names if n not in params]
        if missing:
            raise ParamError(f"missing parameter(s): {', '.join(missing)}")
        if bounds is None:
            bounds = self.bounds()
        else:
            self._check_names(bounds, what="bound")
            unbounded = [n for n in self.names if n not in bounds]
            if unbounded:
                raise ParamError(f"bounds miss parameter(s): {', '.join(unbounded)}")
        out: Params = {}
        for r in self.ranges:
            raw = params[r.name]
            try:
                value = float(raw)
            except (TypeError, ValueError):
                raise ParamError(f"{r.name}: {raw!r} is not a number") from None
            if not math.isfinite(value):
                raise ParamError(f"{r.name}: {value} is not finite")
            lo, hi = bounds[r.name]
            # Tolerance: values that went through a vector round trip may sit an ulp outside.
            tol = 1e-9 * max(1.0, abs(hi - lo))
            if not lo - tol <= value <= hi + tol:
                raise ParamError(f"{r.name} = {value:g} {r.unit} is outside [{lo:g}, {hi:g}] {r.unit}")
            out[r.name] = min(max(value, lo), hi)
        return out

    def to_vector(self, params: Mapping[str, float]) -> np.ndarray:
        return np.array([float(params[n]) for n in self.names])

    def from_vector(self, x: Iterable[float]) -> Params:
        values = [float(v) for v in x]
        if len(values) != self.dims:
            raise ParamError(f"vector has {len(values)} entries, the space has {self.dims}")
        return dict(zip(self.names, values, strict=True))

    def to_unit(self, params: Mapping[str, float]) -> np.ndarray:
        """Map to [0, 1]^d (for optimisers that want normalised inputs)."""
        return (self.to_vector(params) - self.low) / (self.high - self.low)

    def from_unit(self, u: Iterable[float]) -> Params:
        u = np.asarray(list(u), dtype=float)
        return self.from_vector(self.low + np.clip(u, 0.0, 1.0) * (self.high - self.low))

    # -- grid -----------------------------------------------------------------------------------
    def arms(self) -> list[Arm]:
        """All grid cells in row-major order over the parameters (first parameter varies slowest)."""
        cells = itertools.product(*(range(r.cells) for r in self.ranges))
        return [
            Arm(i, cell, {r.name: r.cell_bounds(k) for r, k in zip(self.ranges, cell, strict=True)})
            for i, cell in enumerate(cells)
        ]

    @property
    def n_arms(self) -> int:
        return math.prod(r.cells for r in self.ranges)

    # -- plain data -----------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"ranges": [
            {"name": r.name, "low": r.low, "high": r.high, "unit": r.unit, "cells": r.cells}
            for r in self.ranges
        ]}

    @classmethod
    def from_dict(cls, data: Mapping) -> ParamSpace:
        try:
            items = list(data["ranges"])
        except (KeyError, TypeError):
            raise ParamError("malformed parameter space: no 'ranges' list") from None
        ranges = []
        for i, d in enumerate(items):
            where = f"parameter space range {i} ({d.get('name', '?') if isinstance(d, Mapping) else d!r})"
            try:
                ranges.append(ParamRange(str(d["name"]), float(d["low"]), float(d["high"]),
                                         str(d.get("unit", "")), int(d.get("cells", 1))))
            except KeyError as exc:
                raise ParamError(f"{where}: missing field {exc}") from None
            except (TypeError, ValueError, AttributeError) as exc:
                raise ParamError(f"{where}: {exc}") from None
        return cls(tuple(ranges))

    def _check_names(self, mapping: Mapping, what: str) -> None:
        unknown = [n for n in mapping if n not in self._by_name]
        if unknown:
            raise ParamError(f"unknown {what} name(s): {', '.join(map(str, unknown))}; "
                             f"known: {', '.join(self.names)}")


def _replace(r: ParamRange, **changes) -> ParamRange:
    fields = {"name": r.name, "low": r.low, "high": r.high, "unit": r.unit, "cells": r.cells}
    fields.update(changes)
    return ParamRange(**fields)
