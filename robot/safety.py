"""The one check every command passes before it leaves for an arm.

A plan is approved only if, over all its samples concatenated (the command stream, ``robot.arm``):
every value is finite; it starts at the arm's current joints and at rest and ends at rest; joints stay
inside their position limits; sampled velocities and accelerations, and the ones implied by the sample
steps (finite differences, which also catch jumps within and between segments), stay ``margin_frac``
below the limits; sampled positions, velocities and accelerations agree with each other; and the
elbow, wrists, flange and tool point stay inside the workspace box and above the table plane.  The
first violation raises :class:`SafetyViolation` naming segment, time, joint (or arm point), value and
limit; nothing is sent.  All checks are vectorised over the samples.

An approved plan comes back as a ``CheckedPlan`` whose sample arrays are made read-only, and is
registered so that :meth:`SafetyChecker.check_start` (the arm's last-moment check) can tell it from a
``CheckedPlan`` built by hand.  Only an approved plan can be pickled (to reach the UR5 driver's own
process, ``robot.ur5``); it arrives approved there, read-only again, and that process's
``check_start`` runs against the joints it reads.
"""

from __future__ import annotations

import copyreg
import math
import pickle
import weakref

import numpy as np

from robot.arm import CheckedPlan, CyclePlan, SegmentKind
from robot.config import JOINT_NAMES, SafetyLimits
from robot.kinematics import POINT_NAMES, arm_points_by_joint_m

_APPROVED: dict[int, weakref.ref] = {}


class SafetyViolation(ValueError):
    """A command failed a safety check; nothing was sent.  ``joint`` is a joint or arm-point name."""

    def __init__(self, message: str, *, segment: str = "", time_s: float = float("nan"), joint: str = "",
                 quantity: str = "", value: float = float("nan"), limit: float = float("nan")) -> None:
        super().__init__(message)
        self.segment = segment
        self.time_s = time_s
        self.joint = joint
        self.quantity = quantity
        self.value = value
        self.limit = limit


class SafetyChecker:
    def __init__(self, limits: SafetyLimits) -> None:
        self.limits = limits
        m = 1.0 - limits.margin_frac
        self._qmin = np.asarray(limits.joint_min_rad, dtype=float)
        self._qmax = np.asarray(limits.joint_max_rad, dtype=float)
        self._vmax = np.asarray(limits.max_speed_rad_s, dtype=float) * m
        self._amax = np.asarray(limits.max_accel_rad_s2, dtype=float) * m
        lo_x, lo_y = limits.workspace_min_m
        hi_x, hi_y, hi_z = limits.workspace_max_m
        # Per arm point (POINT_NAMES order, the tool point last): lower and upper corners, (5, 3).
        self._box_lo = np.array([[lo_x, lo_y, limits.table_z_m + limits.link_clearance_m]] * 5)
        self._box_lo[-1, 2] = limits.table_z_m + limits.table_clearance_m
        self._box_hi = np.array([[hi_x, hi_y, hi_z]] * 5)

    # -- public ---------------------------------------------------------------------------------
    def check_plan(self, plan: CyclePlan, current_q_rad) -> CheckedPlan:
        """Approve ``plan`` from the arm's ``current_q_rad`` or raise :class:`SafetyViolation`."""
        q_now = self._joint_vector(current_q_rad, "current joint positions")
        self._check_structure(plan)
        self._check_samples(_Stream(plan), q_now)
        return _approve(plan, q_now.copy(), self.limits.name)

    def check_start(self, checked: CheckedPlan, q_now_rad) -> None:
        """The arm's last check before it moves: an approved plan, these limits, the arm where the plan
        starts (within ``continuity_tol_rad``)."""
        if not is_approved(checked):
            raise SafetyViolation("this CheckedPlan was not approved by SafetyChecker.check_plan"
                                  if isinstance(checked, CheckedPlan)
                                  else f"expected a CheckedPlan, got {type(checked).__name__}")
        if checked.limits_name != self.limits.name:
            raise SafetyViolation(f"the plan was checked against limits {checked.limits_name!r}, "
                                  f"this arm enforces {self.limits.name!r}")
        q_now = self._joint_vector(q_now_rad, "current joint positions")
        err = np.abs(q_now - checked.start_q_rad)
        j = int(np.argmax(err))
        if err[j] > self.limits.continuity_tol_rad:
            first = checked.plan.segments[0].name
            raise SafetyViolation(
                f"{first} t=0.000 s: {JOINT_NAMES[j]} is at {q_now[j]:.4f} rad, the plan starts at "
                f"{checked.start_q_rad[j]:.4f} rad: off by {err[j]:.4f} rad, more than the continuity limit "
                f"{self.limits.continuity_tol_rad:.4f} rad (the arm moved since the plan was checked)",
                segment=first, time_s=0.0, joint=JOINT_NAMES[j], quantity="start offset",
                value=float(err[j]), limit=self.limits.continuity_tol_rad)

    # -- checks ---------------------------------------------------------------------------------
    @staticmethod
    def _joint_vector(q, what: str) -> np.ndarray:
        a = np.asarray(q, dtype=float)
        if a.shape != (6,):
            raise SafetyViolation(f"{what} must be 6 joint values, got shape {a.shape}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            j = int(bad[0])
            raise SafetyViolation(f"{what}: {JOINT_NAMES[j]} is {a[j]}, not finite", joint=JOINT_NAMES[j],
                                  quantity="position", value=float(a[j]))
        return a

    def _check_structure(self, plan: CyclePlan) -> None:
        if not isinstance(plan, CyclePlan):
            raise SafetyViolation(f"expected a CyclePlan, got {type(plan).__name__}")
        if not plan.segments:
            raise SafetyViolation("the plan has no segments")
        if not (math.isfinite(plan.dt_s) and plan.dt_s > 0):
            raise SafetyViolation(f"the plan's control period {plan.dt_s!r} s is not a positive number")
        for seg in plan.segments:
            t = seg.trajectory
            if t.dt_s != plan.dt_s:
                raise SafetyViolation(f"{seg.name}: sampled every {t.dt_s} s, the plan every {plan.dt_s} s",
                                      segment=seg.name)
            for arr in (t.q_rad, t.qd_rad_s, t.qdd_rad_s2):
                if arr.ndim != 2 or arr.shape[1] != 6 or arr.shape[0] != t.q_rad.shape[0] or not arr.shape[0]:
                    raise SafetyViolation(f"{seg.name}: samples must be (N >= 1, 6) arrays of equal length, "
                                          f"got {t.q_rad.shape}, {t.qd_rad_s.shape}, {t.qdd_rad_s2.shape}",
                                          segment=seg.name)
            if seg.kind is SegmentKind.MOVE:
                for what, value, lims in (("moveJ speed", seg.move_speed_rad_s, self._vmax),
                                          ("moveJ acceleration", seg.move_accel_rad_s2, self._amax)):
                    if not (math.isfinite(value) and 0 < value <= lims.min()):
                        raise SafetyViolation(f"{seg.name}: {what} {value} exceeds limit {lims.min():.3g}",
                                              segment=seg.name, joint="all", quantity=what,
                                              value=float(value),
                                              limit=float(lims.min()))

    def _check_samples(self, s: _Stream, q_now: np.ndarray) -> None:
        """All sample checks on the (6, N) stream; each is one reduction unless it finds something."""
        lim = self.limits
        dt = s.dt
        for arr, what in ((s.q, "position"), (s.qd, "velocity"), (s.qdd, "acceleration")):
            if not np.isfinite(arr).all():
                j, k = _first(~np.isfinite(arr))
                s.fail(k, JOINT_NAMES[j], what, arr[j, k], float("nan"), f"{what} {arr[j, k]} is not finite")
        off = np.abs(s.q[:, 0] - q_now)
        if off.max() > lim.continuity_tol_rad:
            j = int(np.argmax(off))
            s.fail(0, JOINT_NAMES[j], "start offset", off[j], lim.continuity_tol_rad,
                   f"starts at {s.q[j, 0]:.4f} rad but the arm is at {q_now[j]:.4f} rad: "
                   f"off by {off[j]:.4f} rad, more than the continuity limit "
                   f"{lim.continuity_tol_rad:.4f} rad")
        for k, when in ((0, "starts"), (s.n - 1, "ends")):
            j = int(np.argmax(np.abs(s.qd[:, k])))
            if abs(s.qd[j, k]) > lim.start_speed_tol_rad_s:
                s.fail(k, JOINT_NAMES[j], "rest velocity", s.qd[j, k], lim.start_speed_tol_rad_s,
                       f"{when} moving at {s.qd[j, k]:.4f} rad/s; a plan {when} at rest "
                       f"(limit {lim.start_speed_tol_rad_s:g} rad/s)")
        self._over(s, s.q, self._qmin, "position", "rad", below=True)
        self._over(s, s.q, self._qmax, "position", "rad", absolute=False)
        self._over(s, s.qd, self._vmax, "velocity", "rad/s")
        step_v = np.diff(s.q, axis=1)
        step_v /= dt
        self._over(s, step_v, self._vmax, "step velocity", "rad/s", offset=1)
        self._over(s, s.qdd, self._amax, "acceleration", "rad/s^2")
        step_a = np.diff(s.qd, axis=1)
        step_a /= dt
        self._over(s, step_a, self._amax, "step acceleration", "rad/s^2", offset=1)
        # Samples must agree: q steps with the trapezoid of qd, qd steps with the trapezoid of qdd.
        q_gap = (step_v - (s.qd[:, 1:] + s.qd[:, :-1]) / 2) * dt
        self._over(s, q_gap, lim.consistency_tol_rad, "position step vs. sampled velocity", "rad", offset=1)
        v_gap = (step_a - (s.qdd[:, 1:] + s.qdd[:, :-1]) / 2) * dt
        self._over(s, v_gap, lim.consistency_tol_rad_s, "velocity step vs. sampled acceleration", "rad/s",
                   offset=1)
        self._check_workspace(s)

    def _check_workspace(self, s: _Stream) -> None:
        pts = arm_points_by_joint_m(s.q, self.limits.robot_model, self.limits.tool_length_m,
                                    float32_trig=True)  # (5, 3, N), < 1 um off
        for ext, bound, side in ((pts.min(axis=2), self._box_lo, "below"),
                                 (pts.max(axis=2), self._box_hi, "above")):
            out = ext < bound if side == "below" else ext > bound
            if not out.any():
                continue
            # earliest sample at which any point leaves the box on any axis
            hits = [(int(np.argmax(pts[p, a] < bound[p, a] if side == "below" else pts[p, a] > bound[p, a])),
                     p, a) for p, a in zip(*np.nonzero(out), strict=True)]
            k, p, axis = min(hits)
            limit = bound[p, axis]
            where = ("the table clearance" if side == "below" and axis == 2 else "the workspace box")
            s.fail(k, POINT_NAMES[p], f"{'xyz'[axis]} position", pts[p, axis, k], limit,
                   f"{'xyz'[axis]} {pts[p, axis, k]:.3f} m is {side} {where} limit {limit:.3f} m "
                   f"(base frame; table plane z {self.limits.table_z_m:.3f} m)")

    @staticmethod
    def _over(s: _Stream, values: np.ndarray, limit: np.ndarray | float, what: str, unit: str,
              below: bool = False, absolute: bool = True, offset: int = 0) -> None:
        """Fail at the earliest sample where ``values`` (6, M) exceeds ``limit`` in magnitude (or, with
        ``absolute=False``, in value; with ``below``, falls below it)."""
        lim = np.broadcast_to(np.asarray(limit, dtype=float), (6,))
        if below:
            bad_rows = values.min(axis=1) < lim
        elif absolute:
            bad_rows = np.maximum(values.max(axis=1), -values.min(axis=1)) > lim
        else:
            bad_rows = values.max(axis=1) > lim
        if not bad_rows.any():
            return
        rows = np.flatnonzero(bad_rows)
        sub = values[rows]
        mask = sub < lim[rows, None] if below else (np.abs(sub) if absolute else sub) > lim[rows, None]
        i, k = _first(mask)
        j = int(rows[i])
        v = float(values[j, k])
        verb = "is below limit" if below else "exceeds limit"
        shown = v if what == "position" else abs(v)
        s.fail(k + offset, JOINT_NAMES[j], what, v, float(lim[j]),
               f"{what} {shown:.4g} {unit} {verb} {lim[j]:.4g} {unit}")


def is_approved(checked) -> bool:
    """Whether ``checked`` is a ``CheckedPlan`` that :meth:`SafetyChecker.check_plan` returned."""
    ref = _APPROVED.get(id(checked))
    return isinstance(checked, CheckedPlan) and ref is not None and ref() is checked


def _approve(plan: CyclePlan, start_q_rad: np.ndarray, limits_name: str) -> CheckedPlan:
    for seg in plan.segments:
        for a in (seg.trajectory.q_rad, seg.trajectory.qd_rad_s, seg.trajectory.qdd_rad_s2):
            a.setflags(write=False)
    checked = CheckedPlan(plan, start_q_rad, limits_name)
    key = id(checked)
    _APPROVED[key] = weakref.ref(checked, lambda _ref, k=key: _APPROVED.pop(k, None))
    return checked


def _reduce_checked(checked: CheckedPlan):
    if not is_approved(checked):
        raise pickle.PicklingError("only a CheckedPlan approved by SafetyChecker.check_plan can be sent "
                                   "to an arm")
    return _approve, (checked.plan, checked.start_q_rad, checked.limits_name)


copyreg.pickle(CheckedPlan, _reduce_checked)


def _first(bad: np.ndarray) -> tuple[int, int]:
    """(row, column) of the earliest column (then lowest row) set in ``bad`` (rows = joints)."""
    k = int(np.argmax(bad.any(axis=0)))
    return int(np.argmax(bad[:, k])), k


class _Stream:
    """All samples of a plan concatenated, joints as rows, with the map back to (segment, time)."""

    def __init__(self, plan: CyclePlan) -> None:
        segs = plan.segments
        self.plan = plan
        self.dt = float(plan.dt_s)
        # (6, N) in C order: joints as contiguous rows, which keeps the reductions and the trig fast
        self.n = sum(s.trajectory.n_samples for s in segs)
        self.q, self.qd, self.qdd = (
            np.concatenate([getattr(s.trajectory, name).T for s in segs], axis=1, out=np.empty((6, self.n)))
            for name in ("q_rad", "qd_rad_s", "qdd_rad_s2"))
        self._starts = np.cumsum([0] + [s.trajectory.n_samples for s in segs])

    def locate(self, k: int) -> tuple[str, float]:
        i = int(np.searchsorted(self._starts, k, side="right") - 1)
        # Samples of a segment after the first begin one period after the previous segment's end.
        return self.plan.segments[i].name, (k - self._starts[i] + (i > 0)) * self.dt

    def fail(self, k: int, joint: str, quantity: str, value: float, limit: float, detail: str) -> None:
        seg, t = self.locate(k)
        raise SafetyViolation(f"{seg} t={t:.3f} s: {joint} {detail}", segment=seg, time_s=t, joint=joint,
                              quantity=quantity, value=float(value), limit=float(limit))
