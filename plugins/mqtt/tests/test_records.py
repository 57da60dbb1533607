"""What a sidecar says of its rows, for the publisher and the mirror alike."""

from __future__ import annotations

import pytest

from companion_plugin_mqtt.mirror import _finished_rows
from companion_plugin_mqtt.records import finished_rows


def test_a_finished_sidecar_gives_its_row_count() -> None:
    assert finished_rows({"finished": True, "rows": 1200}) == 1200
    assert finished_rows({"finished": False, "rows": 1200}) is None


@pytest.mark.parametrize("payload", [b"[1, 2]", b'"text"', b"null", b"\xff\xfe",
                                     b'{"finished": true, "rows": true}',
                                     b'{"finished": true, "rows": "12"}', b"{"])
def test_a_meta_payload_that_is_no_sidecar_finishes_nothing(payload: bytes) -> None:
    """A retained meta message is anyone's who may publish under the prefix: a JSON list, a
    string or garbage must not raise in paho's network thread (it would stop the mirror)."""
    assert _finished_rows(payload) is None
