"""What a run log's records look like: the /sea/state protobuf schema, each JSON topic's schema,
and the names of the end-of-run verdict records.

rrsea_bench/schema/sea_state.proto documents /sea/state (comments, enums); the table below is
what the recorder builds its descriptor from (no protoc at run time). tests/log/test_log_schema.py
checks the two agree field by field. Field numbers are explicit: they are the wire format of
every log already written, so a field is never renumbered and a number never reused.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool
from google.protobuf.message_factory import GetMessageClass
from mcap.records import Channel, Schema

STATE_PROTO = Path(__file__).parent.parent / "schema" / "sea_state.proto"
PACKAGE = "rrsea"
STATE_SCHEMA_NAME = "rrsea.SeaState"
EVENT_SCHEMA_NAME = "rrsea.Event"
CONFIG_SCHEMA_NAME = "rrsea.Config"
# The end-of-run records, appended after the last sample and the end event.
VERDICT_METADATA = "verdict"          # metadata record: outcome, failures, unit, operator, station
METRICS_ATTACHMENT = "metrics.json"   # attachment: the run's metrics.json, byte for byte

_F = descriptor_pb2.FieldDescriptorProto

# Enum values as in the .proto (prefixed: proto3 scopes value names per package). Mirrors
# control.SetpointMode, hal.DriveMode and hal.Fault, which this module must not import
# (the recorder sits below them); a test checks they agree.
ENUMS: dict[str, tuple[tuple[str, int], ...]] = {
    "SetpointMode": (("SETPOINT_MODE_OFF", 0), ("SETPOINT_MODE_TORQUE", 1),
                     ("SETPOINT_MODE_DEFLECTION", 2), ("SETPOINT_MODE_CURRENT", 3),
                     ("SETPOINT_MODE_VELOCITY", 4), ("SETPOINT_MODE_IMPEDANCE", 5)),
    "DriveMode": (("DRIVE_MODE_OFF", 0), ("DRIVE_MODE_CURRENT", 1), ("DRIVE_MODE_VELOCITY", 2),
                  ("DRIVE_MODE_POSITION", 3)),
    "Fault": (("FAULT_NONE", 0), ("FAULT_DRIVE", 1), ("FAULT_ENCODER", 2), ("FAULT_TORQUE_SENSOR", 4),
              ("FAULT_TIMEOUT", 8), ("FAULT_LIMIT", 16)),
}


@dataclass(frozen=True)
class StateField:
    """One field of rrsea.SeaState."""

    number: int     # protobuf field number: the wire format
    name: str
    type: int       # a FieldDescriptorProto.TYPE_*
    meaning: str
    enum: str = ""  # the enum type, for an enum field


# In the order the control loop hands a tick's tuple over (STATE_FIELD_NAMES); that order is
# free to change, the numbers are not.
STATE_FIELDS: tuple[StateField, ...] = (
    StateField(1, "tick", _F.TYPE_UINT64, "tick number from 0"),
    StateField(2, "t_s", _F.TYPE_DOUBLE, "sample time since the run started, s"),
    StateField(3, "phase", _F.TYPE_INT32, "protocol phase index (names in the phase events)"),
    StateField(4, "setpoint_mode", _F.TYPE_ENUM, "what `setpoint` means", "SetpointMode"),
    StateField(5, "setpoint", _F.TYPE_DOUBLE, "the protocol's reference in the mode's unit"),
    StateField(6, "tau_desired_nm", _F.TYPE_DOUBLE, "desired torque, NaN unless torque mode"),
    StateField(7, "tau_model_nm", _F.TYPE_DOUBLE, "spring model at the measured deflection"),
    StateField(8, "tau_sensor_nm", _F.TYPE_DOUBLE, "torque sensor, NaN where there is none"),
    StateField(9, "deflection_rad", _F.TYPE_DOUBLE, "β = θ - q"),
    StateField(10, "inner_angle_rad", _F.TYPE_DOUBLE, "θ, inner plate encoder"),
    StateField(11, "outer_angle_rad", _F.TYPE_DOUBLE, "q, outer plate encoder"),
    StateField(12, "motor_angle_rad", _F.TYPE_DOUBLE, "motor encoder"),
    StateField(13, "motor_velocity_rad_s", _F.TYPE_DOUBLE, "motor velocity from the drive"),
    StateField(14, "velocity_estimate_rad_s", _F.TYPE_DOUBLE, "θ̇ from the controller's differentiator"),
    StateField(15, "motor_current_a", _F.TYPE_DOUBLE, "measured motor current"),
    StateField(16, "command_mode", _F.TYPE_ENUM, "the drive mode sent", "DriveMode"),
    StateField(17, "current_command_a", _F.TYPE_DOUBLE, "current sent, in current mode"),
    StateField(18, "position_command_rad", _F.TYPE_DOUBLE, "motor position sent, in position mode"),
    StateField(19, "faults", _F.TYPE_UINT32, "OR of Fault bits"),
    StateField(20, "lateness_s", _F.TYPE_DOUBLE, "how late the tick started against its deadline"),
    StateField(21, "busy_s", _F.TYPE_DOUBLE, "from the tick's start to its command written (0 simulated)"),
    StateField(22, "drive_temperature_c", _F.TYPE_DOUBLE,
               "the winding's temperature as the drive reports it, °C; NaN where it reports none"),
)
STATE_FIELD_NAMES = tuple(f.name for f in STATE_FIELDS)
# Fields a log written before them lacks, and what such a log reads as there.
ADDED_LATER: dict[str, float] = {"drive_temperature_c": math.nan}


def state_file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """sea_state.proto as a descriptor, built from the table above."""
    fdp = descriptor_pb2.FileDescriptorProto(name="rrsea/sea_state.proto", package=PACKAGE, syntax="proto3")
    for enum_name, values in ENUMS.items():
        enum = fdp.enum_type.add(name=enum_name)
        for value_name, number in values:
            enum.value.add(name=value_name, number=number)
    msg = fdp.message_type.add(name="SeaState")
    for f in STATE_FIELDS:
        field = msg.field.add(name=f.name, number=f.number, type=f.type, label=_F.LABEL_OPTIONAL)
        if f.enum:
            field.type_name = f".{PACKAGE}.{f.enum}"
    return fdp


def state_message_class() -> tuple[Any, bytes]:
    """The SeaState message class and the FileDescriptorSet an MCAP schema record carries."""
    fdp = state_file_descriptor()
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    descriptor = pool.FindMessageTypeByName(STATE_SCHEMA_NAME)
    return GetMessageClass(descriptor), descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


# A time of a run (31 years at most) and a count of ticks or samples: a NaN, an infinity or a
# negative count in a crafted log is refused, not printed as "completed after 1e30 samples".
_NUMBER = {"type": "number", "minimum": 0.0, "maximum": 1e9, "description": "s since the run started"}
_COUNT = {"type": "integer", "minimum": 0, "maximum": 2**53}
EVENT_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": EVENT_SCHEMA_NAME,
    "description": "Something that happened during a run; `kind` says what.",
    "type": "object",
    "required": ["kind", "t_s"],
    "properties": {
        "kind": {"enum": ["phase", "overrun", "end", "bench", "jog", "recovered"],
                 "description": "phase: a protocol phase starts; overrun: ticks skipped after the loop "
                                "was held off; end: why the run ended; bench: a bench tool's log "
                                "starts (station, bench_file); jog: the move a jog made; recovered: "
                                "`rrsea-bench recover` left corrupt records out of this copy (reason)"},
        "t_s": _NUMBER,
        "index": {"type": "integer", "description": "phase: the phase index (SeaState.phase)"},
        "name": {"type": "string", "description": "phase: the phase's name"},
        "first_skipped_tick": {**_COUNT, "description": "overrun: the first tick skipped"},
        "skipped": {**_COUNT, "description": "overrun: how many ticks were skipped"},
        "reason": {"type": "string", "description": "end: 'completed', or what stopped the run"},
        "samples": {**_COUNT, "description": "end: samples in the file"},
        "dropped_samples": {**_COUNT, "description": "end: samples the recorder could not keep"},
        "ticks": {**_COUNT, "description": "end: ticks the loop ran"},
        "skipped_ticks": {**_COUNT, "description": "end: ticks skipped after overruns"},
        "last_command": {"type": ["object", "null"], "description": "end: the last command really sent"},
        "station": {"type": "string", "description": "bench: the bench file's name"},
        "bench_file": {"type": "string", "description": "bench: the bench file's path"},
        "mode": {"type": "string", "description": "jog: what was commanded (position, torque)"},
        "start_inner_deg": {"type": "number", "description": "jog: the inner plate's angle at the start"},
        "target_inner_deg": {"type": ["number", "null"], "description": "jog: where it was sent"},
        "setpoint": {"type": "string", "description": "jog: what /sea/state's setpoint holds"},
    },
}
CONFIG_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": CONFIG_SCHEMA_NAME,
    "description": "What the run was asked to do, on what: one message at the start of the run "
                   "(a protocol's run, or a bench tool's: jog, monitor).",
    "type": "object",
    "properties": {
        "protocol": {"type": "object", "description": "the protocol file as loaded (limits included)"},
        "excitation": {"type": "object", "description": "the excitation, resolved (levels, frequencies)"},
        "bench_tool": {"type": "string", "description": "a bench tool's log: which (jog, monitor)"},
        "settings": {"type": "object", "description": "a bench tool's log: what it was asked"},
        "params": {"type": "object", "description": "the actuator parameters, SI units"},
        "backend": {"type": "string", "description": "the backend's name (sim, hw, ...)"},
        "realtime": {"type": "boolean", "description": "the loop ran on the wall clock"},
        "seed": {"type": "integer", "description": "the simulator's random seed"},
        "backend_settings": {"type": "object", "description": "the backend's settings (hw: the bench file)"},
        "version": {"type": "string", "description": "rrsea-bench's version"},
    },
}
EVENT_SCHEMA_BYTES = json.dumps(EVENT_SCHEMA).encode()
CONFIG_SCHEMA_BYTES = json.dumps(CONFIG_SCHEMA).encode()


# -- the topics and the records every log of this writer starts with --------------------------

STATE_TOPIC = "/sea/state"
EVENTS_TOPIC = "/sea/events"
CONFIG_TOPIC = "/sea/config"

# The ids the writer always gives (schemas and channels in registration order): a reader whose
# copy of the first chunk was lost can still decode the rest. (Logs before the per-topic JSON
# schemas had config on schema 2 too; their own records say so.)
KNOWN_SCHEMAS = {1: Schema(id=1, name=STATE_SCHEMA_NAME, encoding="protobuf", data=state_message_class()[1]),
                 2: Schema(id=2, name=EVENT_SCHEMA_NAME, encoding="jsonschema", data=EVENT_SCHEMA_BYTES),
                 3: Schema(id=3, name=CONFIG_SCHEMA_NAME, encoding="jsonschema", data=CONFIG_SCHEMA_BYTES)}
KNOWN_CHANNELS = {1: Channel(id=1, topic=STATE_TOPIC, message_encoding="protobuf", schema_id=1, metadata={}),
                  2: Channel(id=2, topic=EVENTS_TOPIC, message_encoding="json", schema_id=2, metadata={}),
                  3: Channel(id=3, topic=CONFIG_TOPIC, message_encoding="json", schema_id=3, metadata={})}


_JSON_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,), "array": (list,), "string": (str,), "boolean": (bool,),
    "integer": (int,), "number": (int, float), "null": (type(None),),
}


def json_problem(value: Any, schema: dict[str, Any]) -> str:
    """What makes `value` not a record of `schema` (EVENT_SCHEMA, CONFIG_SCHEMA: their type,
    required keys, each property's type, enum and bounds), '' if nothing. The subset of JSON Schema
    these two use; a crafted record is refused before any code reads a field of it."""
    if problem := _type_problem(value, schema, "the record"):
        return problem
    missing = [key for key in schema.get("required", ()) if key not in value]
    if missing:
        return f"no '{missing[0]}'"
    for key, sub in schema.get("properties", {}).items():
        if key in value and (problem := _type_problem(value[key], sub, f"'{key}'")):
            return problem
    return ""


def _type_problem(value: Any, schema: dict[str, Any], what: str) -> str:
    if "enum" in schema and value not in schema["enum"]:
        return f"{what} is {str(value)[:40]!r}, not one of {', '.join(map(str, schema['enum']))}"
    wanted = schema.get("type")
    if wanted is None:
        return ""
    names = [wanted] if isinstance(wanted, str) else list(wanted)
    is_bool = isinstance(value, bool)   # a bool is an int to Python, not a number to JSON
    ok = any(isinstance(value, _JSON_TYPES[n]) and not (is_bool and n in ("integer", "number"))
             for n in names)
    if not ok:
        return f"{what} is {type(value).__name__}, not {' or '.join(names)}"
    if isinstance(value, int | float) and not is_bool:
        lo, hi = schema.get("minimum"), schema.get("maximum")
        if (lo is not None and not value >= lo) or (hi is not None and not value <= hi):   # NaN: neither
            return f"{what} is {value!r:.40}, not in [{lo}, {hi}]"
    return ""
