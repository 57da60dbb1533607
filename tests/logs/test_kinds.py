"""Which columns are a sensor's and which the autopilot's, when a log has no sidecar."""

from __future__ import annotations

import pytest

from companion_core.logs.model import guess_kind


@pytest.mark.parametrize(("group", "kind"), [
    ("VFR_HUD", "telemetry"),
    ("BATTERY_STATUS[1]", "telemetry"),
    ("NAMED_VALUE_FLOAT[t_air]", "telemetry"),  # a text instance keeps its own case
    ("DISTANCE_SENSOR[0]", "telemetry"),
    ("tmp117", "sensor"),
    ("tmp117@1:0x49", "sensor"),
    ("scd4x", "sensor"),
    (None, "fixed"),
])
def test_without_a_sidecar_the_group_name_decides(group: str | None, kind: str) -> None:
    assert guess_kind(group, None) == kind


def test_with_a_sidecar_its_sensor_list_decides() -> None:
    assert guess_kind("NAMED_VALUE_FLOAT[t_air]", {"tmp117"}) == "telemetry"
    assert guess_kind("tmp117", {"tmp117"}) == "sensor"
