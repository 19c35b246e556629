"""The log's schemas: /sea/state from the checked-in .proto (explicit field numbers, enums), each
JSON topic its own schema with its fields, and logs written before them still read the same."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from rrsea_bench.log import schema as log_schema
from rrsea_bench.log.mcap_records import read_records
from rrsea_bench.log.reader import load_run
from rrsea_bench.log.schema import ADDED_LATER, KNOWN_SCHEMAS, STATE_FIELD_NAMES, STATE_TOPIC
from rrsea_bench.result import RunResult
from rrsea_bench.types import DriveMode, Fault, SetpointMode

OLD_LOG = Path(__file__).parents[1] / "data" / "old_format_run.mcap"  # by the recorder before the .proto
_F = descriptor_pb2.FieldDescriptorProto
_SCALARS = {"double": _F.TYPE_DOUBLE, "int32": _F.TYPE_INT32, "uint32": _F.TYPE_UINT32,
            "uint64": _F.TYPE_UINT64}


def _parse_proto(text: str) -> tuple[dict[str, dict[str, int]], list[tuple[int, str, str]]]:
    """The enums (name → value name → number) and SeaState's fields (number, name, type) of
    the .proto, read as a person reads it: declarations, comments stripped."""
    text = re.sub(r"//[^\n]*", "", text)
    enums = {name: {v: int(n) for v, n in re.findall(r"(\w+)\s*=\s*(\d+)\s*;", body)}
             for name, body in re.findall(r"enum\s+(\w+)\s*\{([^}]*)\}", text)}
    (body,) = re.findall(r"message\s+SeaState\s*\{([^}]*)\}", text)
    fields = [(int(n), name, kind) for kind, name, n in re.findall(r"(\w+)\s+(\w+)\s*=\s*(\d+)\s*;", body)]
    return enums, fields


def test_the_checked_in_proto_and_the_recorders_descriptor_agree_field_by_field() -> None:
    enums, fields = _parse_proto(log_schema.STATE_PROTO.read_text())
    assert enums == {name: dict(values) for name, values in log_schema.ENUMS.items()}
    built = [(f.number, f.name, f.enum or next(k for k, t in _SCALARS.items() if t == f.type))
             for f in log_schema.STATE_FIELDS]
    assert sorted(fields) == sorted(built)
    numbers = [n for n, _, _ in fields]
    assert len(set(numbers)) == len(numbers), "a field number is used twice"
    said = re.search(r"next free number \((\d+)\)", log_schema.STATE_PROTO.read_text())
    assert said is not None and int(said.group(1)) == max(numbers) + 1, "the .proto's header is stale"


@pytest.mark.skipif(shutil.which("protoc") is None, reason="protoc is not installed (apt: protobuf-compiler)")
def test_protoc_compiles_the_proto_to_the_descriptor_the_recorder_writes(tmp_path: Path) -> None:
    out = tmp_path / "set.pb"
    subprocess.run(["protoc", f"-I{log_schema.STATE_PROTO.parent}", f"--descriptor_set_out={out}",
                    log_schema.STATE_PROTO.name], check=True, capture_output=True)
    compiled = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes()).file[0]
    ours = log_schema.state_file_descriptor()
    assert (compiled.package, compiled.syntax) == (ours.package, ours.syntax)

    def fields(fdp: descriptor_pb2.FileDescriptorProto) -> list[tuple[object, ...]]:
        return [(f.name, f.number, f.type, f.type_name, f.label) for f in fdp.message_type[0].field]

    def enums(fdp: descriptor_pb2.FileDescriptorProto) -> list[tuple[object, ...]]:
        return [(e.name, [(v.name, v.number) for v in e.value]) for e in fdp.enum_type]

    assert fields(compiled) == fields(ours) and enums(compiled) == enums(ours)


def test_the_schema_enums_are_the_codes_the_controller_and_the_backends_use() -> None:
    for enum, name, prefix in ((SetpointMode, "SetpointMode", "SETPOINT_MODE_"),
                               (DriveMode, "DriveMode", "DRIVE_MODE_"), (Fault, "Fault", "FAULT_")):
        in_schema = {value_name.removeprefix(prefix): number for value_name, number in log_schema.ENUMS[name]}
        assert in_schema == {key: int(member) for key, member in enum.__members__.items()}, name


def _decoded_states(path: Path) -> list[object]:
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [decoded for _, channel, _, decoded in reader.iter_decoded_messages(topics=[STATE_TOPIC])
                if channel.topic == STATE_TOPIC]


def test_a_new_log_decodes_with_the_mcap_protobuf_decoder_and_names_its_enums(
        quasi_static_run: RunResult) -> None:
    states = _decoded_states(quasi_static_run.mcap_path)
    assert len(states) == len(load_run(quasi_static_run.mcap_path).samples)
    last = states[-1]
    fields = last.DESCRIPTOR.fields_by_name
    setpoint_mode = fields["setpoint_mode"].enum_type
    assert setpoint_mode.full_name == "rrsea.SetpointMode"
    assert setpoint_mode.values_by_number[last.setpoint_mode].name == "SETPOINT_MODE_DEFLECTION"
    assert fields["command_mode"].enum_type.values_by_number[last.command_mode].name == "DRIVE_MODE_POSITION"
    # faults is an OR of bits, so a uint32; the bits' names are in the same file.
    assert fields["faults"].type == fields["faults"].TYPE_UINT32 and last.faults == 0
    fault = last.DESCRIPTOR.file.enum_types_by_name["Fault"]
    assert {v.name: v.number for v in fault.values}["FAULT_LIMIT"] == int(Fault.LIMIT)


def test_a_log_written_before_the_proto_reads_the_same_with_the_new_schema() -> None:
    """Same field numbers, same wire: its own (positional, int32) schema and today's agree."""
    records, damage = read_records(OLD_LOG)
    assert damage is None
    own = DecoderFactory().decoder_for("protobuf", records.schemas[1])
    today = DecoderFactory().decoder_for("protobuf", KNOWN_SCHEMAS[1])
    states = [m for m in records.messages if records.channels[m.channel_id].topic == STATE_TOPIC]
    assert len(states) > 1000
    for message in states[::97]:
        old, new = own(message.data), today(message.data)
        for name in STATE_FIELD_NAMES:
            if name in ADDED_LATER:   # not in its schema: read as ADDED_LATER says
                continue
            a, b = getattr(old, name), getattr(new, name)
            assert a == b or (a != a and b != b), name   # NaN == NaN here
    log = load_run(OLD_LOG)
    assert log.complete and log.verdict is None and log.recorded_metrics() is None
    # A field added since: NaN (the drive reported no temperature), not protobuf's 0 °C.
    assert log.samples.drive_temperature_c.isna().all()
    assert (log.samples.setpoint_mode == int(SetpointMode.DEFLECTION)).all()


def test_each_json_topic_has_its_own_schema_and_every_message_fits_it(quasi_static_run: RunResult) -> None:
    records, _ = read_records(quasi_static_run.mcap_path)
    by_topic = {c.topic: records.schemas[c.schema_id] for c in records.channels.values()}
    events, config = by_topic["/sea/events"], by_topic["/sea/config"]
    assert (events.name, config.name) == ("rrsea.Event", "rrsea.Config")
    assert events.encoding == config.encoding == "jsonschema"
    types = {"string": str, "integer": int, "number": (int, float), "boolean": bool, "object": dict,
             "null": type(None)}
    for schema_record in (events, config):
        schema = json.loads(schema_record.data)
        assert schema["properties"] and all("description" in p for p in schema["properties"].values())
        topic = "/sea/events" if schema_record is events else "/sea/config"
        cids = {c.id for c in records.channels.values() if c.topic == topic}
        payloads = [json.loads(m.data) for m in records.messages if m.channel_id in cids]
        assert payloads
        for payload in payloads:
            assert set(schema.get("required", ())) <= set(payload), payload
            assert set(payload) <= set(schema["properties"]), set(payload) - set(schema["properties"])
            for key, value in payload.items():
                spec = schema["properties"][key]
                if "enum" in spec:
                    assert value in spec["enum"], (key, value)
                else:
                    kinds = spec["type"] if isinstance(spec["type"], list) else [spec["type"]]
                    assert isinstance(value, tuple(types[k] for k in kinds)), (key, value)
