"""The vehicle id and the topic tree: what the mirror accepts is what a vehicle may be."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from companion_plugin_mqtt import topics
from companion_plugin_mqtt.options import MqttOptions
from companion_plugin_mqtt.topics import Parsed, Topics, default_vehicle_id, parse


@pytest.mark.parametrize("vehicle", [".", "..", "a/b", "+", "#", "", "rover 7"])
def test_a_vehicle_id_the_mirror_would_drop_is_refused_up_front(vehicle: str) -> None:
    with pytest.raises(ValidationError, match="one topic level"):
        MqttOptions(host="broker", vehicle=vehicle)


def test_every_topic_a_vehicle_publishes_parses_back() -> None:
    tree = Topics("fleet/north", "rover-7.b")
    stem = "00042_20261213-103005"
    assert parse(tree.status, "fleet/north") == Parsed("rover-7.b", "status")
    assert parse(tree.meta(stem), "fleet/north") == Parsed("rover-7.b", "meta", stem)
    assert parse(tree.rows(stem, 1200), "fleet/north") == Parsed("rover-7.b", "rows", stem, 1200)
    assert parse("fleet/north/../status", "fleet/north") is None
    assert parse(f"fleet/north/v/{stem}/rows/-1", "fleet/north") is None


def test_without_a_machine_id_the_made_id_is_kept(tmp_path: Path,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """A Pi whose /etc/machine-id is empty gets one random id, kept (synced, atomically) in
    the log directory: the same after a restart, and no temporary file left behind."""
    monkeypatch.setattr(topics, "MACHINE_ID_FILES", (tmp_path / "missing",))
    logs = tmp_path / "logs"
    made = default_vehicle_id(logs)
    assert made.startswith("cm-") and len(made) == 15
    assert default_vehicle_id(logs) == made
    assert sorted(p.name for p in logs.iterdir()) == [".vehicle-id"]
    (logs / ".vehicle-id").write_text("")  # an empty file (an older, torn write): a new id
    assert default_vehicle_id(logs).startswith("cm-")


def test_a_machine_id_gives_a_stable_id_that_does_not_reveal_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    machine = tmp_path / "machine-id"
    machine.write_text("0123456789abcdef0123456789abcdef\n")
    monkeypatch.setattr(topics, "MACHINE_ID_FILES", (machine,))
    first = default_vehicle_id(tmp_path / "a")
    assert first == default_vehicle_id(tmp_path / "b")
    assert first.startswith("cm-") and "0123456789ab" not in first
    assert not (tmp_path / "a").exists()  # nothing written when the machine id serves

