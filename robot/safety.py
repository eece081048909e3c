"""The one check every command passes before it leaves for an arm.

A plan is approved only if, over all its samples concatenated (the command stream, ``robot.arm``):
every value is finite; it starts at the arm's current joints and at rest and ends at rest; joints stay
inside their position limits; sampled velocities and accelerations, and the ones implied by the sample
steps (finite differences, which also catch jumps within and between segments), stay ``margin_frac``
below the limits; sampled positions, velocities and accelerations agree with each other; and the
elbow, wrists, flange and tool point stay inside the workspace box and above the table plane.  The
first violation raises :class:`SafetyViolation` naming segment, time, joint (or arm point), value and
limit; nothing is sent.  All checks are vectorised over the samples, a chunk at a time, segment by
segment in order.  A segment whose very sample arrays passed before, read-only ever since, is not
checked again (the reset and shakes are the same read-only arrays in every plan from q_up): every plan
still has its start, its end and every join between segments checked.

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
_CHUNK = 1024  # samples per chunk of the sample checks: temporaries of ~100 KB at most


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
        self._q_tol = np.full(6, limits.consistency_tol_rad)
        self._qd_tol = np.full(6, limits.consistency_tol_rad_s)
        self._passed: dict[int, tuple[weakref.ref, ...]] = {}  # id(q_rad) -> the segment's arrays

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
        """All sample checks, segment by segment in order: the start, the end and the joins of every
        plan; the samples of each segment unless these very arrays passed before (:meth:`_passed_before`),
        a chunk at a time (each check one reduction per chunk unless it finds something)."""
        lim = self.limits
        q0, qd0, _ = s.window(0, 1)
        off = np.abs(q0[:, 0] - q_now)
        if off.max() > lim.continuity_tol_rad:  # (a NaN compares False: its segment's check names it)
            j = int(np.argmax(off))
            s.fail(0, JOINT_NAMES[j], "start offset", off[j], lim.continuity_tol_rad,
                   f"starts at {q0[j, 0]:.4f} rad but the arm is at {q_now[j]:.4f} rad: "
                   f"off by {off[j]:.4f} rad, more than the continuity limit "
                   f"{lim.continuity_tol_rad:.4f} rad")
        for k, qd, when in ((0, qd0[:, 0], "starts"), (s.n - 1, s.window(s.n - 1, s.n)[1][:, 0], "ends")):
            j = int(np.argmax(np.abs(qd)))
            if abs(qd[j]) > lim.start_speed_tol_rad_s:
                s.fail(k, JOINT_NAMES[j], "rest velocity", qd[j], lim.start_speed_tol_rad_s,
                       f"{when} moving at {qd[j]:.4f} rad/s; a plan {when} at rest "
                       f"(limit {lim.start_speed_tol_rad_s:g} rad/s)")
        if len(s.plan.segments) > 1:  # the joins: the step into each later segment's first sample
            self._check_steps(s, *s.joins(), index=s.join_index)
        for first, last in self._unchecked_runs(s):
            a, b = int(s.starts[first]), int(s.starts[last + 1])
            q, qd, qdd = s.window(a, b)
            for arr, what in ((q, "position"), (qd, "velocity"), (qdd, "acceleration")):
                if not np.isfinite(arr).all():
                    j, k = _first(~np.isfinite(arr))
                    s.fail(a + k, JOINT_NAMES[j], what, arr[j, k], float("nan"),
                           f"{what} {arr[j, k]} is not finite")
            for c in range(0, b - a, _CHUNK):
                d = min(c + _CHUNK, b - a)
                self._check_points(s, q[:, c:d], qd[:, c:d], qdd[:, c:d], offset=a + c)
                lo = max(c - 1, 0)
                self._check_steps(s, (q[:, lo:d - 1], qd[:, lo:d - 1], qdd[:, lo:d - 1]),
                                  (q[:, lo + 1:d], qd[:, lo + 1:d], qdd[:, lo + 1:d]), offset=a + lo + 1)
            for seg in s.plan.segments[first:last + 1]:
                self._remember(seg.trajectory)

    def _unchecked_runs(self, s: _Stream) -> list[tuple[int, int]]:
        """(first, last) segment indices of each run of consecutive segments to check (checked as one
        block: fewer, longer reductions)."""
        runs: list[list[int]] = []
        for i, seg in enumerate(s.plan.segments):
            if self._passed_before(seg.trajectory):
                continue
            if runs and runs[-1][1] == i - 1:
                runs[-1][1] = i
            else:
                runs.append([i, i])
        return [(a, b) for a, b in runs]

    def _passed_before(self, tr) -> bool:
        """Whether these very sample arrays passed here before and stayed read-only since (then they
        are unchanged): the reset and the shakes are the same read-only arrays in every plan from q_up
        (``robot.primitives`` builds them once), so a session checks only each fling and the joins."""
        refs = self._passed.get(id(tr.q_rad))
        arrays = (tr.q_rad, tr.qd_rad_s, tr.qdd_rad_s2)
        return (refs is not None and all(r() is a for r, a in zip(refs, arrays, strict=True))
                and not any(_writeable(a) for a in arrays))

    def _remember(self, tr) -> None:
        arrays = (tr.q_rad, tr.qd_rad_s, tr.qdd_rad_s2)
        if any(_writeable(a) for a in arrays):
            return  # a plan's own arrays may still change: checked every time
        key = id(tr.q_rad)
        self._passed[key] = tuple(weakref.ref(a, lambda _r, k=key: self._passed.pop(k, None))
                                  for a in arrays)

    def _check_points(self, s: _Stream, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, offset: int) -> None:
        """Samples (6, M), the first at stream index ``offset``, against the joint limits and the
        workspace.  A chunk at a time keeps every temporary small: whole-stream temporaries (a UR5e cycle
        has ~6700 samples) came fresh from the OS at each call, and their page faults cost more than the
        arithmetic."""
        self._over(s, q, self._qmin, "position", "rad", below=True, offset=offset)
        self._over(s, q, self._qmax, "position", "rad", absolute=False, offset=offset)
        self._over(s, qd, self._vmax, "velocity", "rad/s", offset=offset)
        self._over(s, qdd, self._amax, "acceleration", "rad/s^2", offset=offset)
        self._check_workspace(s, q, offset)

    def _check_steps(self, s: _Stream, before: tuple, after: tuple, offset: int = 0,
                     index: np.ndarray | None = None) -> None:
        """The steps from ``before`` to ``after`` ((q, qd, qdd), (6, M) each), step k arriving at stream
        sample ``offset + k`` (or ``index[k]``): the velocities and accelerations they imply, and whether
        the samples agree with each other (q steps with the trapezoid of qd, qd steps with the trapezoid
        of qdd)."""
        (q0, qd0, qdd0), (q1, qd1, qdd1) = before, after
        dt = s.dt
        at = {"offset": offset, "index": index}
        step_v = q1 - q0
        step_v /= dt
        self._over(s, step_v, self._vmax, "step velocity", "rad/s", **at)
        step_a = qd1 - qd0
        step_a /= dt
        self._over(s, step_a, self._amax, "step acceleration", "rad/s^2", **at)
        q_gap = (step_v - (qd1 + qd0) / 2) * dt
        self._over(s, q_gap, self._q_tol, "position step vs. sampled velocity", "rad", **at)
        v_gap = (step_a - (qdd1 + qdd0) / 2) * dt
        self._over(s, v_gap, self._qd_tol, "velocity step vs. sampled acceleration", "rad/s", **at)

    def _check_workspace(self, s: _Stream, q: np.ndarray, offset: int) -> None:
        pts = arm_points_by_joint_m(q, self.limits.robot_model, self.limits.tool_length_m,
                                    float32_trig=True)  # (5, 3, M), < 1 um off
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
            s.fail(k + offset, POINT_NAMES[p], f"{'xyz'[axis]} position", pts[p, axis, k], limit,
                   f"{'xyz'[axis]} {pts[p, axis, k]:.3f} m is {side} {where} limit {limit:.3f} m "
                   f"(base frame; table plane z {self.limits.table_z_m:.3f} m)")

    @staticmethod
    def _over(s: _Stream, values: np.ndarray, limit: np.ndarray, what: str, unit: str,
              below: bool = False, absolute: bool = True, offset: int = 0,
              index: np.ndarray | None = None) -> None:
        """Fail at the earliest sample where ``values`` (6, M) exceeds ``limit`` (6,) in magnitude (or,
        with ``absolute=False``, in value; with ``below``, falls below it).  Column k is stream sample
        ``offset + k``, or ``index[k]``."""
        if below:
            bad_rows = values.min(axis=1) < limit
        elif absolute:
            bad_rows = (values.max(axis=1) > limit) | (values.min(axis=1) < -limit)
        else:
            bad_rows = values.max(axis=1) > limit
        if not bad_rows.any():
            return
        rows = np.flatnonzero(bad_rows)
        sub = values[rows]
        mask = sub < limit[rows, None] if below else (np.abs(sub) if absolute else sub) > limit[rows, None]
        i, k = _first(mask)
        j = int(rows[i])
        v = float(values[j, k])
        verb = "is below limit" if below else "exceeds limit"
        shown = v if what == "position" else abs(v)
        s.fail(int(index[k]) if index is not None else k + offset, JOINT_NAMES[j], what, v, float(limit[j]),
               f"{what} {shown:.4g} {unit} {verb} {limit[j]:.4g} {unit}")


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


def _writeable(a: np.ndarray) -> bool:
    """Whether ``a``'s samples can change through ``a`` or any array it is a view of."""
    while a is not None:
        if a.flags.writeable:
            return True
        a = a.base if isinstance(a.base, np.ndarray) else None
    return False


def _first(bad: np.ndarray) -> tuple[int, int]:
    """(row, column) of the earliest column (then lowest row) set in ``bad`` (rows = joints)."""
    k = int(np.argmax(bad.any(axis=0)))
    return int(np.argmax(bad[:, k])), k


class _Stream:
    """The plan's samples as one stream (segments concatenated), joints as rows, with the map back to
    (segment, time).  Only what a check needs is copied: a segment's samples, or a window across a join."""

    def __init__(self, plan: CyclePlan) -> None:
        self.plan = plan
        self.dt = float(plan.dt_s)
        self.starts = np.cumsum([0] + [s.trajectory.n_samples for s in plan.segments])
        self.n = int(self.starts[-1])

    def window(self, k0: int, k1: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Stream samples ``k0`` to ``k1`` (excluded), across segment joins, as (6, k1 - k0) C-order
        arrays (contiguous rows keep the reductions and the trig fast)."""
        parts = []
        for seg, a, b in self.spans():
            if a < k1 and b > k0:
                tr = seg.trajectory
                lo, hi = max(k0, a) - a, min(k1, b) - a
                parts.append((tr.q_rad[lo:hi], tr.qd_rad_s[lo:hi], tr.qdd_rad_s2[lo:hi]))
        return tuple(np.ascontiguousarray(np.concatenate([p[m] for p in parts]).T) for m in range(3))

    @property
    def join_index(self) -> np.ndarray:
        """Stream index of each later segment's first sample."""
        return self.starts[1:-1]

    def joins(self) -> tuple[tuple, tuple]:
        """((q, qd, qdd) of each segment's last sample but the last segment's, (q, qd, qdd) of each later
        segment's first sample), (6, segments - 1) each."""
        trs = [seg.trajectory for seg in self.plan.segments]
        names = ("q_rad", "qd_rad_s", "qdd_rad_s2")
        before = tuple(np.array([getattr(t, n)[-1] for t in trs[:-1]]).T for n in names)
        after = tuple(np.array([getattr(t, n)[0] for t in trs[1:]]).T for n in names)
        return before, after

    def spans(self):
        """(segment, first, end) stream indices of each segment."""
        for seg, a, b in zip(self.plan.segments, self.starts[:-1], self.starts[1:], strict=True):
            yield seg, int(a), int(b)

    def locate(self, k: int) -> tuple[str, float]:
        i = int(np.searchsorted(self.starts, k, side="right") - 1)
        # Samples of a segment after the first begin one period after the previous segment's end.
        return self.plan.segments[i].name, (k - self.starts[i] + (i > 0)) * self.dt

    def fail(self, k: int, joint: str, quantity: str, value: float, limit: float, detail: str) -> None:
        seg, t = self.locate(k)
        raise SafetyViolation(f"{seg} t={t:.3f} s: {joint} {detail}", segment=seg, time_s=t, joint=joint,
                              quantity=quantity, value=float(value), limit=float(limit))
