"""Rows to a real broker and back: live, after outages, restarts and kill -9."""

from __future__ import annotations

import itertools
import json

from mqtt_support import identical, rows_of, wait_until


def test_a_flight_arrives_byte_for_byte(broker, make_vehicle, make_mirror, tmp_path) -> None:
    ground = tmp_path / "ground"
    mirror = make_mirror(broker.options(), ground)
    vehicle = make_vehicle(broker.options(batch_interval=0.0))
    vehicle.fly(20.0)
    wait_until(lambda: vehicle.publisher.rows_acked >= 100, what="live rows acknowledged")
    vehicle.land()
    (log,) = vehicle.logs()
    assert rows_of(log) == 100
    wait_until(lambda: mirror.stats.completed == 1, what="the mirror to finish the log")
    assert identical(vehicle.directory, ground / vehicle.mqtt.vehicle)
    copy = ground / vehicle.mqtt.vehicle / log.name
    assert not copy.stat().st_mode & 0o222  # finished: read-only, as on the vehicle
    assert json.loads(copy.with_suffix(".json").read_bytes())["finished"] is True
    assert mirror.stats.duplicates == 0 and mirror.stats.completed == 1


def times_of(path) -> list[float]:
    import csv

    with path.open(newline="", encoding="utf-8") as handle:
        return [float(row[0]) for row in list(csv.reader(handle, delimiter=";"))[1:]]


def test_a_broker_outage_mid_flight_loses_nothing(own_broker, make_vehicle, make_mirror,
                                                  tmp_path) -> None:
    """The broker stops for 30 s of the flight, then comes back: the CSV has every row, and
    the mirror ends identical, with the backlog sent from the file."""
    ground = tmp_path / "ground"
    mirror = make_mirror(own_broker.options(), ground)
    vehicle = make_vehicle(own_broker.options(batch_interval=0.2, catchup_rate=500.0))
    vehicle.fly(10.0)
    wait_until(lambda: vehicle.publisher.rows_acked >= 50, what="the first 10 s delivered")
    own_broker.stop()
    wait_until(lambda: not vehicle.publisher.connected, what="the publisher to notice")
    vehicle.fly(30.0)  # 30 s of flight with no broker: 150 rows only in the CSV
    acked_during_outage = vehicle.publisher.rows_acked
    assert acked_during_outage == 50
    own_broker.start()
    vehicle.fly(20.0)
    wait_until(lambda: vehicle.publisher.rows_acked >= 300, timeout=60,
               what="the backlog and the live rows delivered")
    vehicle.land()
    (log,) = vehicle.logs()
    times = times_of(log)
    assert len(times) == 300  # the CSV never missed a row
    assert all(abs(b - a - 0.2) < 1e-6 for a, b in itertools.pairwise(times))
    wait_until(lambda: mirror.stats.completed == 1, timeout=60, what="the mirror to finish")
    assert identical(vehicle.directory, ground / vehicle.mqtt.vehicle)


def test_the_outage_backlog_waits_on_disk_not_in_memory(own_broker, make_vehicle) -> None:
    """While the broker is away, nothing is read or queued: paho's queue stays empty and the
    state says exactly what the broker acknowledged."""
    vehicle = make_vehicle(own_broker.options(batch_interval=0.2))
    vehicle.fly(2.0)
    wait_until(lambda: vehicle.publisher.rows_acked == 10, what="delivery")
    own_broker.stop()
    wait_until(lambda: not vehicle.publisher.connected, what="the publisher to notice")
    vehicle.fly(600.0)
    assert len(vehicle.publisher.client._out_messages) <= vehicle.publisher.options.max_inflight
    assert vehicle.publisher.rows_sent <= 10 + 100  # at most one batch went out as it dropped
    path = vehicle.directory / ".mqtt-delivery.json"
    wait_until(path.exists, what="the state file (synced once a second)")
    (entry,) = json.loads(path.read_text())["files"].values()
    assert entry["rows"] == 10 and entry["done"] is False


def test_a_large_backfill_opens_the_logs_one_at_a_time(broker, make_vehicle, tmp_path) -> None:
    """A Pi with years of logs meets a broker for the first time: the logs are sent oldest
    first, and the ones waiting their turn are not held open (a thousand of them would run
    the service out of file descriptors)."""
    from companion_plugin_mqtt.delivery import Publisher
    from companion_plugin_mqtt.options import MqttOptions

    logs = tmp_path / "logs"
    for _ in range(8):  # eight flights with no broker
        earlier = make_vehicle(broker.options(host="127.0.0.1", port=1), directory=logs)
        earlier.fly(30.0)
        earlier.land()
    options = MqttOptions.model_validate(broker.options(vehicle="backfill", catchup_rate=0.5))
    publisher = Publisher(logs, options, vehicle="backfill", rate=0.5)
    publisher.start()
    try:
        wait_until(lambda: publisher.rows_acked > 0, what="the first rows acknowledged")
        assert len(publisher.tracks) == 8
        opened = [name for name, track in publisher.tracks.items() if track.fd is not None]
        assert opened == [min(publisher.tracks)]  # the oldest, and only it
    finally:
        publisher.stop()
