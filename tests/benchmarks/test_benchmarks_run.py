"""Every benchmark runs in ``--quick`` mode and writes a well-formed result.

The figures of a quick run mean nothing (the machine is shared and the runs are a fraction of
a second), so nothing here is timed: the test proves the scripts work end to end, print their
table and store the machine-readable result with the fields docs/performance.md relies on.
The scripts run in parallel so the whole test takes about as long as the slowest one.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = ("cpu", "ingest", "rowloop", "startup", "scaling", "csv_sink", "convert", "mqtt",
           "web", "budget", "offline")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    out = tmp_path_factory.mktemp("bench-results")
    documents: dict[str, dict[str, Any]] = {}
    # the MQTT one (a broker and two services of its own) runs after the others, so that its
    # load does not starve their short real-time windows
    documents.update(_run(out, [n for n in SCRIPTS if n != "mqtt"]))
    documents.update(_run(out, ["mqtt"]))
    return documents


def _run(out: Path, names: list[str]) -> dict[str, dict[str, Any]]:
    procs = {}
    for name in names:
        # one as a module, the others as files: both ways of running them are documented
        how = ["-m", f"benchmarks.{name}"] if name == "csv_sink" else [
            str(ROOT / "benchmarks" / f"{name}.py")]
        procs[name] = subprocess.Popen(
            [sys.executable, *how, "--quick", "--results-dir", str(out)],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    documents = {}
    failures = []
    for name, proc in procs.items():
        stdout, stderr = proc.communicate(timeout=180)
        if proc.returncode != 0:
            failures.append(f"{name} exited {proc.returncode}:\n{stderr[-2000:]}")
            continue
        assert "| " in stdout, f"{name} printed no table:\n{stdout[-1000:]}"
        path = out / f"{name}-quick.json"
        assert path.is_file(), f"{name} wrote no {path.name}"
        documents[name] = json.loads(path.read_text())
    assert not failures, "\n\n".join(failures)
    return documents


@pytest.mark.parametrize("name", SCRIPTS)
def test_each_result_describes_its_run_and_machine(
    results: dict[str, dict[str, Any]], name: str
) -> None:
    doc = results[name]
    assert doc["schema"] == 1
    assert doc["benchmark"] == name
    assert doc["quick"] is True
    machine = doc["machine"]
    assert machine["nproc"] >= 1
    assert machine["cpu_model"]
    assert machine["python"].count(".") == 2
    assert machine["packages"]["pymavlink"]
    assert machine["packages"]["companion-core"]


def test_cpu_measures_the_service_beside_the_reference(
    results: dict[str, dict[str, Any]]
) -> None:
    scenarios = results["cpu"]["scenarios"]
    for name in ("service", "reference"):
        cores = scenarios[name]["cores"]
        assert _number(cores["median"]) and cores["median"] >= 0
        assert scenarios[name]["peak_rss_kib"] > 0
        # the simulator runs in its own process and is accounted separately
        assert _number(scenarios[name]["simulator_cores"]["median"])
    assert scenarios["service"]["baseline"] == "reference"
    # a window of half a second may fall where the reference is still importing (no CPU used):
    # then there is no ratio, never a made-up one
    ratio = scenarios["service"]["ratio_to_baseline"]
    if scenarios["reference"]["cores"]["median"] > 0:
        assert ratio == pytest.approx(
            scenarios["service"]["cores"]["median"] / scenarios["reference"]["cores"]["median"])
    else:
        assert ratio is None
    assert isinstance(results["cpu"]["meets_target"], bool)


def test_ingest_folds_every_message_and_compares_with_raw_pymavlink(
    results: dict[str, dict[str, Any]]
) -> None:
    doc = results["ingest"]
    res = doc["results"]
    # the source parsed exactly the messages pymavlink finds in the same bytes
    assert res["tlog_source"]["messages"] == res["tlog_parse_buffer"]["messages"]
    assert res["tlog_source"]["messages"] == doc["messages_per_pass"]
    for key in ("tlog_source", "tlog_parse_buffer", "tlog_mavutil"):
        assert _number(res[key]["msgs_per_s"]) and res[key]["msgs_per_s"] > 0, key
    # a live pty in --quick mode is a short real-time window: on a loaded machine it may see no
    # message at all, so only the shape of the figure is checked (no timed assertions)
    for key in ("pty_source", "pty_parse_buffer", "pty_recv_match"):
        assert _number(res[key]["msgs_per_s"]) and res[key]["msgs_per_s"] >= 0, key
    link = doc["link_msgs_per_s"]
    assert link["921600"] == pytest.approx(8 * link["115200"])
    assert _number(doc["ratios"]["tlog_source_vs_parse_buffer"])
    assert 10 < doc["mix"]["mean_bytes_weighted"] < 280  # a MAVLink 2 packet's bounds


def test_rowloop_reports_both_loops_at_each_rate(results: dict[str, dict[str, Any]]) -> None:
    doc = results["rowloop"]
    for rate in doc["rates"]:
        for loop in ("deadline", "sleep"):
            entry = doc["results"][f"{loop}@{rate:g}"]
            for metric in ("rate_error_pct", "late_p99_ms", "jitter_p99_ms"):
                assert _number(entry[metric]), (loop, rate, metric)
            assert all(run["ticks"] > 0 for run in entry["runs"])


def test_startup_times_the_first_row_against_the_reference(
    results: dict[str, dict[str, Any]]
) -> None:
    doc = results["startup"]
    for name, summary in doc["results"].items():
        assert _number(summary["median"]) and summary["median"] > 0, name
    assert _number(doc["ratios"]["service_no_link"])
    assert doc["cli_floor_s"]["median"] > 0


def test_scaling_reports_cpu_and_memory_per_point(results: dict[str, dict[str, Any]]) -> None:
    res = results["scaling"]["results"]
    assert set(res) == {"sensors:1", "messages:10"}
    for point in res.values():
        assert _number(point["cores"]) and point["peak_rss_kib"] >= point["rss_kib"] > 0
        assert point["columns"] > 3  # time, utc, state and at least one value column
    # six sensors and ten message types make more columns than one sensor and the rover's
    assert res["messages:10"]["columns"] != res["sensors:1"]["columns"]


def test_csv_sink_is_compared_with_the_stdlib_writer(results: dict[str, dict[str, Any]]) -> None:
    doc = results["csv_sink"]
    for name, summary in doc["results"].items():
        assert _number(summary["median"]) and summary["median"] > 0, name
    assert doc["ratios_to_csv_writer"]["csv_writer"] == 1.0
    assert doc["columns"] > 3


def test_convert_is_compared_with_raw_pymavlink_and_replay_is_measured(
    results: dict[str, dict[str, Any]]
) -> None:
    doc = results["convert"]
    res = doc["results"]
    # the conversion counted every frame pymavlink finds in the same bytes
    assert res["convert"]["messages"] == res["parse_buffer"]["messages"] > 0
    assert res["convert"]["rows"] > 0
    assert _number(doc["ratio_paired_cpu"]) and isinstance(doc["meets_target"], bool)
    assert _number(res["replay"]["wakeups_per_s"]) and res["replay"]["cpu_percent"] >= 0


def test_mqtt_compares_the_sink_with_paho_and_with_no_sink(
    results: dict[str, dict[str, Any]]
) -> None:
    res = results["mqtt"]["results"]
    forms = res["payloads"]
    assert len(forms) == 3 and all(_number(f["bytes_per_row"]) for f in forms.values())
    catch_up = res["catch_up"]
    assert catch_up["rows"] > 0 and _number(catch_up["ratio"])
    assert isinstance(catch_up["meets_target"], bool)
    for entry in res["latency"].values():
        assert entry["rows"] >= 0
    assert _number(res["cpu"]["extra_cores"])


def test_web_measures_the_service_with_and_without_the_page(
    results: dict[str, dict[str, Any]]
) -> None:
    doc = results["web"]
    phases = doc["phases"]
    assert set(phases) == {"without_web", "web_idle", "web_one_browser", "without_web_again"}
    for name, entry in phases.items():
        assert _number(entry["service_cores"]["median"]), name
        assert (entry["web_cores"] is None) == name.startswith("without_web"), name
    publisher = doc["publisher"]
    assert _number(publisher["status_on"]["median"]) and _number(publisher["status_off"]["median"])
    cost = doc["publish_cost"]
    assert cost["cpu_ms"] > 0 and cost["bytes"] > 1000  # six sensors and the rover's messages
    weight = doc["page_weight"]
    assert weight["live_page_bytes"] > weight["status_event_bytes"] > 500
    assert weight["flight_page_bytes"] > 50_000  # uPlot itself is 51 kB


def test_budget_measures_cpu_wakeups_and_memory_beside_a_bare_reader(
    results: dict[str, dict[str, Any]]
) -> None:
    doc = results["budget"]
    service, reader = doc["scenarios"]["service"], doc["scenarios"]["batch_reader"]
    for figures in (service, reader):
        assert _number(figures["cores"]["median"]) and figures["cores"]["median"] > 0
        assert figures["peak_rss_mib"]["median"] > 10
        assert figures["wakeups_per_s"]["median"] > 0
    assert service["baseline"] == "batch_reader" and _number(service["cpu_ratio_to_baseline"])
    # the service's threads are told apart (row loop, bus, MAVLink, writer)
    assert {"row-loop", "companion-bus-1", "companion-write"} <= set(service["thread_cores"])
    assert doc["targets"]["wakeups_per_s"] == 25.0


def test_offline_compares_show_and_export_with_pandas(
    results: dict[str, dict[str, Any]]
) -> None:
    doc = results["offline"]
    assert doc["rows"] > 0 and doc["bytes"] > 0
    for name in ("show", "pandas_show", "export", "pandas_export", "export_python"):
        assert _number(doc["results"][name]["median"]), name
    assert _number(doc["ratios"]["show"]) and _number(doc["ratios"]["export"])
