"""What the values mean: "unknown" values from the definitions, float32 text, the docs' list."""

from __future__ import annotations

import logging
import math
import re
import struct
import types
from pathlib import Path

import pytest

from companion_core.sinks.csv import format_cell
from companion_core.telemetry.mavlink.columns import (
    dialect_module,
    message_class,
    message_columns,
    shortest_float32,
    value_extractor,
)
from companion_core.telemetry.mavlink.definitions import (
    FieldDefinition,
    field_definitions,
    iter_derived,
)
from companion_core.telemetry.mavlink.profiles import PROFILES, stream_plan
from companion_core.telemetry.mavlink.sentinels import (
    dialect_sentinels,
    from_attribute,
    from_description,
    markdown_table,
    message_sentinels,
    parse_value,
)

DOC = Path(__file__).resolve().parents[2] / "docs" / "csv-format.md"
MARKERS = ("<!-- sentinels:start -->", "<!-- sentinels:end -->")


@pytest.fixture(scope="module")
def dialect():
    return dialect_module("ardupilotmega")


def as_row(dialect, name, msg):
    cls = message_class(dialect, name)
    extract = value_extractor(cls, message_sentinels(dialect, name))
    return dict(zip([c.field for c in message_columns(cls)], extract(msg), strict=True))


def test_the_definitions_come_from_the_xml_shipped_with_pymavlink(dialect) -> None:
    definitions = field_definitions(dialect)
    battery = definitions["BATTERY_STATUS"]
    assert battery["temperature"].invalid == "INT16_MAX"
    assert battery["voltages"].invalid == "[UINT16_MAX]" and battery["voltages"].array_length == 10
    assert "INT16_MAX for unknown temperature" in battery["temperature"].description
    # included files are followed: GLOBAL_POSITION_INT lives in standard.xml, which common.xml
    # includes, which ardupilotmega.xml includes
    assert definitions["GLOBAL_POSITION_INT"]["hdg"].invalid == "UINT16_MAX"
    assert "SIMSTATE" in definitions  # ardupilotmega's own


def test_the_streamed_rules_are_the_rules_of_the_whole_definitions(dialect) -> None:
    # the service derives the rules while reading (keeping no definition); the same rules come
    # out of every definition read and kept
    expected: dict[str, list] = {}
    for message, fields in field_definitions(dialect).items():
        for definition in fields.values():
            rule = from_attribute(definition, dialect)
            if rule is None and definition.invalid is None:
                rule = from_description(definition)
            if rule is not None:
                expected.setdefault(message, []).append(rule)
    rules = dialect_sentinels(dialect)
    assert {m: list(r) for m, r in rules.items()} == expected
    assert len(rules) > 50 and "BATTERY_STATUS" in rules


def fake_dialect(directory: Path, files: dict[str, str]) -> types.ModuleType:
    """A dialect module whose XML (``main.xml`` and what it includes) is ``files``."""
    for name, text in files.items():
        (directory / name).write_text(text)
    module = types.ModuleType("main")
    module.__file__ = str(directory / "main.py")
    return module


def message_xml(name: str, fields: str, include: str = "") -> str:
    return (f"<mavlink>{include}<enums><enum name='E'><entry value='1' name='E_ONE'>"
            f"<description>one</description><param index='1'>p</param></entry></enum></enums>"
            f"<messages><message id='1' name='{name}'>{fields}</message></messages></mavlink>")


def test_a_file_that_cannot_be_read_gives_nothing_and_the_others_their_fields(
        tmp_path, caplog) -> None:
    dialect = fake_dialect(tmp_path, {
        "main.xml": message_xml(
            "A", "<field type='uint16_t' name='x' invalid='UINT16_MAX'>x</field>"
                 "<field type='uint8_t' name='y'>y</field>",
            include="<include>good.xml</include><include>broken.xml</include>"),
        "good.xml": message_xml("B", "<field type='int8_t' name='z'>Use -1 if unknown</field>"),
        # cut off after a whole message: no field of it may count
        "broken.xml": message_xml("C", "<field type='uint8_t' name='w'>w</field>").replace(
            "</messages></mavlink>", "</messages><mess"),
    })
    with caplog.at_level(logging.WARNING, "companion.telemetry.mavlink"):
        names = list(iter_derived(dialect, lambda d: f"{d.message}.{d.name}"))
    assert names == ["A.x", "A.y", "B.z"]
    assert "cannot read the MAVLink definitions" in caplog.text and "broken.xml" in caplog.text
    # what derive returns None for is dropped; the rest keeps the files' order
    invalid = list(iter_derived(dialect, lambda d: d.invalid))
    assert invalid == ["UINT16_MAX"]
    assert [(m, r.field, r.value) for m, found in dialect_sentinels(dialect).items()
            for r in found] == [("A", "x", 65535), ("B", "z", -1)]


def test_battery_status_unknowns_are_empty_and_real_values_stay(packets, dialect) -> None:
    msg = packets.decoded(
        "BATTERY_STATUS", id=0, battery_function=1, type=1, temperature=32767,
        voltages=[16012] + [65535] * 9, current_battery=-1, current_consumed=-1,
        energy_consumed=-1, battery_remaining=-1, time_remaining=0, charge_state=1,
        voltages_ext=[0, 0, 0, 0], mode=0, fault_bitmask=0,
    )
    row = as_row(dialect, "BATTERY_STATUS", msg)
    assert row["voltages[0]"] == 16012
    assert [row[f"voltages[{i}]"] for i in range(1, 10)] == [None] * 9
    for field in ("temperature", "current_battery", "current_consumed", "energy_consumed",
                  "battery_remaining", "time_remaining"):
        assert row[field] is None, field
    assert [row[f"voltages_ext[{i}]"] for i in range(4)] == [None] * 4
    # values that look like the sentinels of other fields, or are meaningful zeros, stay
    assert row["id"] == 0 and row["mode"] == 0 and row["charge_state"] == 1
    known = packets.decoded("BATTERY_STATUS", id=1, temperature=2512, voltages=[4010, 4003]
                            + [65535] * 8, current_battery=0, battery_remaining=0,
                            time_remaining=600)
    row = as_row(dialect, "BATTERY_STATUS", known)
    assert (row["temperature"], row["current_battery"], row["battery_remaining"],
            row["time_remaining"]) == (2512, 0, 0, 600)
    assert [row["voltages[0]"], row["voltages[1]"], row["voltages[2]"]] == [4010, 4003, None]


def test_sys_status_gps_and_rc_unknowns(packets, dialect) -> None:
    sys_status = as_row(dialect, "SYS_STATUS", packets.decoded(
        "SYS_STATUS", voltage_battery=65535, current_battery=-1, battery_remaining=-1, load=500))
    assert (sys_status["voltage_battery"], sys_status["current_battery"],
            sys_status["battery_remaining"], sys_status["load"]) == (None, None, None, 500)
    gps = as_row(dialect, "GPS_RAW_INT", packets.decoded(
        "GPS_RAW_INT", eph=65535, epv=121, vel=65535, cog=65535, satellites_visible=255,
        fix_type=0, lat=0))
    assert (gps["eph"], gps["epv"], gps["vel"], gps["cog"], gps["satellites_visible"]) == (
        None, 121, None, None, None)
    assert gps["fix_type"] == 0 and gps["lat"] == 0  # no sentinel declared: a zero is a zero
    rc = as_row(dialect, "RC_CHANNELS", packets.decoded("RC_CHANNELS", rssi=255, chan1_raw=1500))
    assert rc["rssi"] is None and rc["chan1_raw"] == 1500  # rssi: from its description


def test_array_rules_each_element_first_element_and_all_zero(dialect) -> None:
    def rule(name: str, kind: str, invalid: str):
        return from_attribute(FieldDefinition("M", name, kind, invalid, ""), dialect)

    assert rule("voltages", "uint16_t[10]", "[UINT16_MAX]").scope == "each"
    covariance = rule("covariance", "float[9]", "[NaN:]")
    assert covariance.scope == "first" and math.isnan(covariance.value)
    # a quaternion with zero components is a real rotation: only all zeros means "unknown"
    assert rule("quaternion", "float[4]", "[0]").scope == "all"
    assert rule("ids", "uint8_t[4]", "[0]").scope == "each"
    assert rule("x", "int16_t", "INT16_MAX").value == 32767
    assert rule("x", "uint16_t", "0xFFFF").value == 65535
    assert rule("x", "uint8_t", "MAV_LANDED_STATE_UNDEFINED").value == 0  # an enum entry
    assert rule("voltages", "uint16_t[10]", "UINT16_MAX") is None  # scalar text on an array
    assert parse_value("INT8_MIN") == -128 and math.isnan(parse_value("NAN"))


def test_whole_array_rules_blank_the_array(packets, dialect) -> None:
    cls = message_class(dialect, "ATTITUDE_QUATERNION")
    extract = value_extractor(cls, message_sentinels(dialect, "ATTITUDE_QUATERNION"))
    fields = [c.field for c in message_columns(cls)]

    def offset(values):
        msg = packets.decoded("ATTITUDE_QUATERNION", q1=1.0, repr_offset_q=values)
        row = dict(zip(fields, extract(msg), strict=True))
        return [row[f"repr_offset_q[{i}]"] for i in range(4)]

    assert offset([0.0, 0.0, 0.0, 0.0]) == [None] * 4
    assert offset([1.0, 0.0, 0.0, 0.0]) == [1.0, 0.0, 0.0, 0.0]


def test_descriptions_count_only_in_the_fixed_phrasings() -> None:
    def rule(name: str, kind: str, text: str):
        return from_description(FieldDefinition("M", name, kind, None, text))

    assert rule("rssi", "uint8_t", "Values: [0-254], 255: invalid/unknown.").value == 255
    assert rule("t", "int32_t", "Remaining time, 0: autopilot does not provide it").value == 0
    assert rule("w", "uint16_t", "Weight. If unknown, set to: UINT16_MAX").value == 65535
    assert rule("c", "uint16_t", "Cycles. UINT16_MAX: field not provided.").value == 65535
    assert rule("v", "uint16_t[4]", "Cells above the count should have a value of 0, where "
                "zero indicates not supported").scope == "each"
    # a zero that is also a real reading, a value that does not fit the type, text
    assert rule("mode", "uint8_t", "Default (0) is not supported or normal use") is None
    assert rule("s", "int16_t", "Axis, [-1000,1000]. Set to 0 if invalid.") is None
    assert rule("u", "uint8_t", "-1: not provided") is None
    assert rule("name", "char[10]", "0: not provided") is None
    assert rule("used", "uint8_t[20]", "0: Satellite not used, 1: used") is None


def test_every_profile_message_has_its_rules_and_the_doc_lists_them(dialect) -> None:
    names = list(dict.fromkeys(name for profile in PROFILES.values() for name in profile))
    names += [n for n in stream_plan("custom") if n not in names]
    table = markdown_table(dialect, names)
    doc = DOC.read_text(encoding="utf-8")
    start, end = (doc.index(marker) for marker in MARKERS)
    listed = doc[start + len(MARKERS[0]):end].strip()
    assert listed == table.strip(), (
        "docs/csv-format.md lists other 'unknown' values than the definitions: paste\n" + table)
    for expected in ("| BATTERY_STATUS | `temperature` | 32767 |",
                     "| SYS_STATUS | `current_battery` | -1 |",
                     "| GLOBAL_POSITION_INT | `hdg` | 65535 |"):
        assert expected in listed


@pytest.mark.parametrize("value", [0.1, 584.0, 0.09999999404, 1e-7, 3.3e38, -12.34567, 16.1])
def test_float32_values_are_the_shortest_text_that_reads_back_the_same(value) -> None:
    (f32,) = struct.unpack("<f", struct.pack("<f", value))
    short = shortest_float32(f32)
    text = format_cell(short, ";")
    assert struct.unpack("<f", struct.pack("<f", float(text)))[0] == f32
    digits = re.sub(r"e.*|[-.]", "", text).strip("0")
    assert len(digits) <= 9
    for fewer in range(1, len(digits)):  # nothing shorter reads back as the same float32
        shorter = float(format(f32, f".{fewer}g"))
        assert struct.unpack("<f", struct.pack("<f", shorter))[0] != f32


def test_vfr_hud_alt_is_written_as_sent(packets, dialect) -> None:
    row = as_row(dialect, "VFR_HUD", packets.decoded("VFR_HUD", alt=0.1, climb=-0.3,
                                                     groundspeed=2.0))
    assert format_cell(row["alt"], ";") == "0.1"  # the float32 was 0.100000001490116
    assert format_cell(row["climb"], ";") == "-0.3"
    assert format_cell(row["groundspeed"], ";") == "2.0"
    double = as_row(dialect, "GLOBAL_POSITION_INT_COV", packets.decoded(
        "GLOBAL_POSITION_INT_COV", time_usec=1, lat=1))
    assert double["lat"] == 1  # integers untouched
