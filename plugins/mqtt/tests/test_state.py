"""The delivery state file: what a damaged one costs."""

from __future__ import annotations

import json
from pathlib import Path

from companion_plugin_mqtt.state import DeliveryState


def test_a_damaged_entry_of_the_delivery_state_is_dropped_not_fatal(tmp_path: Path) -> None:
    """One hand-edited or damaged entry costs that log a resend, never the sink's start."""
    (tmp_path / ".mqtt-delivery.json").write_text(json.dumps({
        "format": "companion-mqtt-delivery", "format_version": 1, "target": "t",
        "done_through": 3, "files": {"00004_20261213-103005.csv": 5,
                                     "00005_20261213-103005.csv": {"rows": 7, "offset": 90}}}))
    state = DeliveryState.load(tmp_path, "t")
    assert state.done_through == 3
    assert list(state.files) == ["00005_20261213-103005.csv"]
    assert state.files["00005_20261213-103005.csv"].rows == 7
