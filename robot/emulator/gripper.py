"""The emulated Robotiq gripper behind the URCap's ASCII socket (port 63352), stepped with the controller.

It answers what ``robot.robotiq`` sends (``GET VAR`` -> ``VAR value``, ``SET VAR value ...`` ->
``ack``) and follows the register semantics of Robotiq's 2F-85 manual, simplified:

- ``ACT`` 0 resets (STA 0, faults cleared); 0 -> 1 activates: STA 1 for ``activation_s`` while the
  fingers open fully (what they held falls), then STA 3.
- With STA 3, ``GTO`` 1 and no major fault the fingers move towards the requested position (``POS``,
  echoed as ``PRE``) at a rate set by ``SPE``; OBJ is 0 while they move.  Closing on an object stops
  them at its contact position with OBJ 2; reaching the requested position gives OBJ 3.  A motion
  request without activation sets fault 0x07.
- The object is what the tests place between the jaws (``set_object``).  Taken away while pinched, the
  fingers go on closing to the requested position and OBJ becomes 3, as a real gripper reports a lost
  object; opening releases it.
- ``inject_fault(code)``: a major fault (>= 0x08) stops the fingers until a reset and re-activation.
"""

from __future__ import annotations

from robot.robotiq import OBJ_AT_POSITION, OBJ_CONTACT_CLOSING, OBJ_MOVING, STA_ACTIVE

_WRITABLE = ("ACT", "GTO", "ATR", "ADR", "POS", "SPE", "FOR")
_FULL_STROKE_S = (2.0, 0.6)  # full stroke at SPE 0 and at SPE 255 (2F-85: 20-150 mm/s)


class EmulatedRobotiq:
    def __init__(self, *, object_present: bool = False, contact_position: int = 228,
                 activation_s: float = 0.3) -> None:
        self.activation_s = float(activation_s)
        self.regs = {"ACT": 0, "GTO": 0, "ATR": 0, "ADR": 0, "POS": 0, "SPE": 255, "FOR": 150}
        self.sta = 0
        self.obj = OBJ_AT_POSITION
        self.flt = 0
        self.position = 0.0
        self.object_present = bool(object_present)
        self.contact_position = int(contact_position)
        self._activating_s = 0.0
        self._pinched = False  # the fingers stopped on the object while closing

    # -- the socket protocol ------------------------------------------------------------------------
    def handle(self, line: str) -> str:
        words = line.split()
        if len(words) == 2 and words[0] == "GET":
            value = self._get(words[1])
            return "?" if value is None else f"{words[1]} {value}"
        if len(words) >= 3 and words[0] == "SET" and len(words) % 2 == 1:
            pairs = list(zip(words[1::2], words[2::2], strict=True))
            try:
                values = [(name, int(v)) for name, v in pairs]
            except ValueError:
                return "?"
            if any(name not in _WRITABLE or not 0 <= v <= 255 for name, v in values):
                return "?"
            for name, v in values:
                self._set(name, v)
            return "ack"
        return "?"

    def _get(self, name: str) -> int | None:
        if name in self.regs and name != "POS":
            return self.regs[name]
        return {"POS": round(self.position), "PRE": self.regs["POS"], "STA": self.sta, "OBJ": self.obj,
                "FLT": self.flt}.get(name)

    def _set(self, name: str, value: int) -> None:
        was = self.regs[name]
        self.regs[name] = value
        if name == "ACT" and value == 0:
            self.sta, self.flt, self._activating_s = 0, 0, 0.0
        elif name == "ACT" and was == 0 and value == 1:
            self.sta, self._activating_s = 1, self.activation_s
        elif name in ("GTO", "POS") and self.regs["GTO"] == 1:
            if self.sta != STA_ACTIVE:
                self.flt = 0x07
            elif self.flt < 0x08:
                self.flt = 0  # a valid command clears a minor fault
                if round(self.position) != self.regs["POS"]:
                    self.obj = OBJ_MOVING

    # -- the device ---------------------------------------------------------------------------------
    def set_object(self, present: bool, contact_position: int | None = None) -> None:
        self.object_present = bool(present)
        if contact_position is not None:
            if not 0 < int(contact_position) < 255:
                raise ValueError(f"contact_position must be in 1-254, got {contact_position!r}")
            self.contact_position = int(contact_position)
        if not present and self._pinched:
            self._pinched = False
            if self.obj == OBJ_CONTACT_CLOSING:
                self.obj = OBJ_MOVING  # the fingers close on into the space the object left

    def inject_fault(self, code: int) -> None:
        if not 0x05 <= int(code) <= 0x0F:
            raise ValueError(f"Robotiq fault codes are 0x05-0x0F, got {code!r}")
        self.flt = int(code)

    def step(self, dt_s: float) -> None:
        if self.sta == 1:
            self._activating_s -= dt_s
            self._travel(0.0, dt_s, speed=255)
            if self._activating_s <= 0 and round(self.position) == 0:
                self.sta, self.obj = STA_ACTIVE, OBJ_AT_POSITION
            return
        if self.sta != STA_ACTIVE or self.regs["GTO"] != 1 or self.flt >= 0x08 or self.obj != OBJ_MOVING:
            return
        target = float(self.regs["POS"])
        contact = float(self.contact_position)
        blocked = self.object_present and self.position <= contact <= target
        stop_at = contact if blocked else target
        self._travel(stop_at, dt_s, self.regs["SPE"])
        if self.position == stop_at:
            self.obj = OBJ_CONTACT_CLOSING if blocked else OBJ_AT_POSITION
            self._pinched = blocked

    def _travel(self, goal: float, dt_s: float, speed: int) -> None:
        slow, fast = _FULL_STROKE_S
        step = 255.0 / (slow + (fast - slow) * speed / 255.0) * dt_s
        if abs(goal - self.position) <= step:
            self.position = goal
        else:
            self.position += step if goal > self.position else -step
        if self._pinched and self.position < self.contact_position - 10:
            self._pinched = self.object_present = False  # opened: nothing holds the object, it falls

    def snapshot(self) -> dict:
        return {"position": round(self.position), "requested": self.regs["POS"], "sta": self.sta,
                "obj": self.obj, "flt": self.flt, "object_present": self.object_present,
                "contact_position": self.contact_position, "speed": self.regs["SPE"],
                "force": self.regs["FOR"]}
