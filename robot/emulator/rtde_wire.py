"""The RTDE wire format (protocol version 2) as a UR controller speaks it on port 30004.

Every message is ``uint16 size`` (header included) + ``uint8 type`` + payload, big-endian.  A client
asks for a protocol version, reads the controller version, sets up one output recipe (frequency +
comma-separated field names) and any number of input recipes (field names), then sends START; from
then on the controller streams DATA packages of the output recipe and the client sends DATA packages
of its input recipes, each led by its recipe id.  Field types follow UR's RTDE guide.
"""

from __future__ import annotations

import re
import struct

HEADER = struct.Struct(">HB")

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

# RTDE type name -> struct format (without byte order).
TYPE_FORMATS = {
    "BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
    "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I",
}

_VECTOR6D = ("target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q",
             "actual_qd", "actual_current", "joint_control_output", "actual_TCP_pose", "actual_TCP_speed",
             "actual_TCP_force", "target_TCP_pose", "target_TCP_speed", "joint_temperatures",
             "actual_joint_voltage", "payload_inertia", "ft_raw_wrench", "actual_current_as_torque",
             "actual_current_window", "external_force_torque")
_VECTOR3D = ("actual_tool_accelerometer", "elbow_position", "elbow_velocity", "payload_cog")
_DOUBLE = ("timestamp", "actual_execution_time", "speed_scaling", "target_speed_fraction", "actual_momentum",
           "actual_main_voltage", "actual_robot_voltage", "actual_robot_current", "standard_analog_input0",
           "standard_analog_input1", "standard_analog_output0", "standard_analog_output1", "io_current",
           "tool_analog_input0", "tool_analog_input1", "tool_output_current", "tool_temperature",
           "tcp_force_scalar", "payload", "joint_position_deviation_ratio", "collision_detection_ratio",
           "speed_slider_fraction", "standard_analog_output_0", "standard_analog_output_1")
_UINT32 = ("robot_status_bits", "safety_status_bits", "runtime_state", "analog_io_types", "tool_mode",
           "tool_analog_input_types", "output_bit_registers0_to_31", "output_bit_registers32_to_63",
           "input_bit_registers0_to_31", "input_bit_registers32_to_63", "script_control_line",
           "speed_slider_mask", "standard_analog_output_mask", "time_scale_source", "tool_output_mode")
_INT32 = ("robot_mode", "safety_mode", "safety_status", "tool_output_voltage")
_UINT64 = ("actual_digital_input_bits", "actual_digital_output_bits",
           "actual_configurable_digital_output_bits")
_UINT8 = ("standard_digital_output_mask", "standard_digital_output", "configurable_digital_output_mask",
          "configurable_digital_output", "tool_digital_output_mask", "tool_digital_output",
          "standard_analog_output_type", "tool_digital_output0_mode", "tool_digital_output1_mode")

FIELD_TYPES: dict[str, str] = {}
for _names, _type in ((_VECTOR6D, "VECTOR6D"), (_VECTOR3D, "VECTOR3D"), (_DOUBLE, "DOUBLE"),
                      (_UINT32, "UINT32"), (_INT32, "INT32"), (_UINT64, "UINT64"), (_UINT8, "UINT8")):
    for _name in _names:
        FIELD_TYPES[_name] = _type
FIELD_TYPES["joint_mode"] = "VECTOR6INT32"

_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPES = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}


def field_type(name: str) -> str | None:
    """RTDE type of an output/input field, or None when the controller has no such field."""
    m = _REGISTER.match(name)
    if m:
        index = int(m.group(3))
        kind = m.group(2)
        if kind == "bit":
            return "BOOL" if 64 <= index <= 127 else None
        return _REGISTER_TYPES[kind] if index <= 47 else None
    return FIELD_TYPES.get(name)


def recipe_struct(types: list[str]) -> struct.Struct:
    """The big-endian layout of a DATA package of this recipe, recipe id byte first."""
    return struct.Struct(">B" + "".join(TYPE_FORMATS[t] for t in types))


def field_widths(types: list[str]) -> list[int]:
    """How many scalars each field occupies in the flat tuple ``recipe_struct(types).unpack`` gives."""
    return [int(TYPE_FORMATS[t][:-1] or 1) for t in types]


def message(msg_type: int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), msg_type) + payload


def split_messages(buffer: bytearray) -> list[tuple[int, bytes]]:
    """Pop every complete message from ``buffer``; what is left is the start of the next one."""
    out = []
    while len(buffer) >= HEADER.size:
        size, msg_type = HEADER.unpack_from(buffer)
        if size < HEADER.size:
            raise ValueError(f"RTDE message size {size} is smaller than its header")
        if len(buffer) < size:
            break
        out.append((msg_type, bytes(buffer[HEADER.size:size])))
        del buffer[:size]
    return out
