"""The web app in process (Starlette's TestClient, the whole ASGI stack with the guard): what the
pages are fed, the downloads, and every refusal."""

from __future__ import annotations

import base64
import json
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from companion_core.logs.catalog import list_directory
from companion_core.logs.stats import summarize
from companion_core.web.guard import MAX_FAILURES, MAX_HEADER_BYTES, MAX_TARGET

from .conftest import status_document


def names(log_dir: Path) -> list[str]:
    return sorted(p.stem for p in log_dir.glob("*.csv"))


# --- what the pages show ----------------------------------------------------------------------


def test_flights_are_the_logs_list_with_gap_counts(client: Any, log_dir: Path) -> None:
    listed = client.get("/api/flights").json()
    rows = listed["flights"]
    assert [r["name"] for r in rows] == names(log_dir)[::-1]  # newest first
    expected = {info.path.stem: (info, summarize(info)) for _, info in list_directory(log_dir)}
    for row in rows:
        info, summary = expected[row["name"]]
        assert row["index"] == info.index and row["rows"] == info.rows == summary.rows
        assert row["duration_s"] == info.duration_s and row["started_utc"] == info.started_utc
        assert (row["start_reason"], row["end_reason"]) == (info.start_reason, info.end_reason)
        assert row["gaps"] == {"link_lost": len(summary.link_lost),
                               "sensor_faults": len(summary.sensor_faults),
                               "stale": len(summary.stale),
                               "missing_rows": len(summary.missing_rows)}
        # no absolute path of the Pi's file system in what the page gets
        assert row["path"] == info.path.name and str(log_dir) not in json.dumps(row)
    first = rows[-1]
    assert first["gaps"]["link_lost"] == 1 and first["gaps"]["sensor_faults"] >= 1
    assert first["simulated"] is False  # the scripted flight is not a --sim run
    assert listed["parquet"] is True


def test_simulated_is_shown_when_the_sidecar_says(client: Any, log_dir: Path) -> None:
    sidecar = sorted(log_dir.glob("*.json"))[0]
    data = json.loads(sidecar.read_text())
    data["simulated"] = True
    os.chmod(sidecar, 0o644)
    sidecar.write_text(json.dumps(data))
    rows = {r["name"]: r for r in client.get("/api/flights").json()["flights"]}
    assert rows[sidecar.stem]["simulated"] is True


def test_flight_summary_is_logs_show(client: Any, log_dir: Path) -> None:
    name = names(log_dir)[0]
    document = client.get(f"/api/flights/{name}").json()
    (_, info), _ = list_directory(log_dir)
    expected = summarize(info).to_json()
    assert document["rows"] == expected["rows"] and document["gaps"] == expected["gaps"]
    assert document["columns"] == expected["columns"]
    assert document["log"]["file"] == f"{name}.csv"
    assert str(log_dir) not in json.dumps(document)


def test_series_keeps_gaps_and_every_numeric_column(client: Any, log_dir: Path,
                                                   logs_kit: Any) -> None:
    name = names(log_dir)[0]
    series = client.get(f"/api/flights/{name}/series").json()
    csv_path = log_dir / f"{name}.csv"
    _, rows = logs_kit.read_rows(csv_path)
    assert series["rows"] == len(rows) and not series["reduced"]
    assert series["time"] == [float(r[0]) for r in rows]
    cells = logs_kit.column_cells(csv_path, "shtc3.humidity (%RH)")
    values = series["values"]["shtc3.humidity (%RH)"]
    assert [v is None for v in values] == [c == "" for c in cells]  # the unplugged span
    assert [v for v in values if v is not None] == [float(c) for c in cells if c]
    (start, end), = series["link_lost"]
    assert (start, end) == pytest.approx(logs_kit.LINK_LOST, abs=0.11)
    groups = {c["group"] for c in series["columns"]}
    assert groups == {"tmp117", "shtc3", "VFR_HUD", "SYS_STATUS"}
    # the sensors' lines come first; a MAVLink group's when asked for
    assert {n.split(".")[0] for n in series["values"]} == {"tmp117", "shtc3"}
    vfr = client.get(f"/api/flights/{name}/series?groups=VFR_HUD").json()
    assert set(vfr["values"]) == {"VFR_HUD.groundspeed (m/s)", "VFR_HUD.alt (m)"}
    assert vfr["time"] == series["time"]
    alt = logs_kit.column_cells(csv_path, "VFR_HUD.alt (m)")
    assert [v for v in vfr["values"]["VFR_HUD.alt (m)"] if v is not None] == [
        float(c) for c in alt if c]
    assert client.get(f"/api/flights/{name}/series?groups=nothing").json()["values"] == {}


def test_long_series_are_reduced_to_min_and_max_per_slice() -> None:
    from companion_core.web.flights import MAX_POINTS, reduce

    count = 3 * MAX_POINTS
    times = [i * 0.1 for i in range(count)]
    spike = [float("nan") if i < 10 else 1.0 for i in range(count)]
    spike[5000] = 99.0
    t, values = reduce(times, {"x": spike}, [])
    assert len(t) == MAX_POINTS and t == sorted(t) and t[0] == 0.0 and t[-1] == times[-1]
    line = values["x"]
    assert max(v for v in line if v is not None) == 99.0  # the one-row spike survives
    assert line[0] is None  # a slice without any value stays a gap


def test_status_passes_the_document_on_with_its_age(client: Any, status_path: Path) -> None:
    document = status_document()
    status_path.write_text(json.dumps(document))
    body = client.get("/api/status").json()
    assert body["status"] == document
    assert body["channel"]["present"] and body["channel"]["running"]
    assert 0 <= body["channel"]["age_s"] < 30 and not body["channel"]["stale"]
    status_path.write_text(json.dumps(status_document(monotonic=document["monotonic"] - 60)))
    channel = client.get("/api/status").json()["channel"]
    assert channel["stale"] and not channel["running"]
    status_path.unlink()
    channel = client.get("/api/status").json()["channel"]
    assert not channel["present"] and "not running" in channel["problem"]


def test_pages_and_assets_are_served_from_the_package(client: Any, log_dir: Path) -> None:
    for path in ("/", "/flights", f"/flights/{names(log_dir)[0]}", "/static/live.js",
                 "/static/vendor/uplot/uPlot.iife.min.js"):
        response = client.get(path)
        assert response.status_code == 200, path
    assert client.get("/flights/00099_20260101-000000").status_code == 404
    html = client.get("/").text
    assert "http://" not in html and "https://" not in html  # nothing from a CDN


# --- downloads --------------------------------------------------------------------------------


def test_downloads_are_byte_identical(client: Any, log_dir: Path) -> None:
    for name in names(log_dir):
        for which, suffix in (("csv", ".csv"), ("sidecar", ".json")):
            response = client.get(f"/api/flights/{name}/{which}")
            assert response.status_code == 200
            assert response.content == (log_dir / f"{name}{suffix}").read_bytes()
            assert f'filename="{name}{suffix}"' in response.headers["content-disposition"]


def test_parquet_export_is_made_outside_the_log_directory(client: Any, log_dir: Path,
                                                          tmp_path: Path) -> None:
    before = sorted(p.name for p in log_dir.iterdir())
    name = names(log_dir)[0]
    response = client.get(f"/api/flights/{name}/parquet")
    assert response.status_code == 200
    out = tmp_path / "got.parquet"
    out.write_bytes(response.content)
    table = pq.read_table(out)
    sidecar = json.loads((log_dir / f"{name}.json").read_text())
    assert table.num_rows == sidecar["rows"]
    assert table.column_names == [c["name"] for c in sidecar["columns"]]
    assert sorted(p.name for p in log_dir.iterdir()) == before


def test_a_log_still_being_written_is_cut_at_the_size_it_had(client: Any,
                                                              log_dir: Path) -> None:
    name = names(log_dir)[-1]
    path = log_dir / f"{name}.csv"
    os.chmod(path, 0o644)
    size = path.stat().st_size
    flights = client.app.app.state.flights
    opened = flights.open_file(flights.find(name), "csv")
    with path.open("ab") as handle:
        handle.write(b"1;2;3\n")
    assert opened.size == size and b"".join(opened.chunks()) == path.read_bytes()[:size]
    assert opened.fd is None
    opened.close()  # again: nothing happens


def test_head_requests_leave_no_file_open(client: Any, log_dir: Path) -> None:
    name = names(log_dir)[0]
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(20):
        response = client.head(f"/api/flights/{name}/csv")
        assert response.status_code == 200 and response.content == b""
        assert int(response.headers["content-length"]) == (log_dir / f"{name}.csv").stat().st_size
    assert len(os.listdir("/proc/self/fd")) < before + 5


# --- refusals ---------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["POST", "PUT", "DELETE", "PATCH", "OPTIONS"])
def test_only_reading_methods(client: Any, log_dir: Path, method: str) -> None:
    name = names(log_dir)[0]
    for path in ("/", "/api/flights", f"/api/flights/{name}/csv"):
        response = client.request(method, path)
        assert response.status_code == 405, (method, path)
        assert response.headers["allow"] == "GET, HEAD"
    assert (log_dir / f"{name}.csv").exists()


@pytest.mark.parametrize("path", [
    "/api/flights/..%2F..%2Fetc%2Fpasswd/csv",
    "/api/flights/../../etc/passwd",
    "/api/flights/%2e%2e/csv",
    "/static/../app.py",
    "/static/%2e%2e/app.py",
    "/static/..%2f..%2fsettings.py",
    "/api/flights/00001_20261213-103000.csv/csv",
    "/api/flights/00001_20261213-103000%00/csv",
])
def test_path_traversal_is_refused(client: Any, path: str) -> None:
    response = client.get(path)
    assert response.status_code in (400, 404)
    assert b"root:" not in response.content and b"def " not in response.content


def test_a_symlink_out_of_the_log_directory_is_not_served(client: Any, log_dir: Path,
                                                          tmp_path: Path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("time (s);utc;state\nTOP SECRET\n")
    (log_dir / "00050_20261213-120000.csv").symlink_to(secret)
    (log_dir / "00051_20261213-120000.csv").write_text("time (s);utc;state\n")
    (log_dir / "00051_20261213-120000.json").symlink_to(secret)
    listed = [r["name"] for r in client.get("/api/flights").json()["flights"]]
    assert "00050_20261213-120000" not in listed and "00051_20261213-120000" not in listed
    for name in ("00050_20261213-120000", "00051_20261213-120000"):
        for what in ("", "/csv", "/sidecar", "/series"):
            response = client.get(f"/api/flights/{name}{what}")
            assert response.status_code == 404 and b"SECRET" not in response.content


def test_a_file_swapped_for_a_symlink_after_listing_is_not_followed(
    client: Any, log_dir: Path, tmp_path: Path
) -> None:
    flights = client.app.app.state.flights
    name = names(log_dir)[0]
    flight = flights.find(name)
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP SECRET")
    (log_dir / f"{name}.csv").unlink()
    (log_dir / f"{name}.csv").symlink_to(secret)
    with pytest.raises(OSError):
        flights.open_file(flight, "csv")


def test_requests_with_a_body_or_a_huge_address_are_refused(client: Any) -> None:
    response = client.get("/api/flights", headers={"content-length": str(50 << 20)})
    assert response.status_code == 413
    response = client.request("GET", "/api/flights", content=b"x" * 100)
    assert response.status_code == 413
    response = client.get("/api/flights", headers={"transfer-encoding": "chunked"})
    assert response.status_code == 413
    response = client.get("/api/flights?" + "a" * (MAX_TARGET + 1))
    assert response.status_code == 414
    response = client.get("/api/flights", headers={"x-big": "a" * MAX_HEADER_BYTES})
    assert response.status_code == 431


def test_loopback_answers_only_to_loopback_host_names(client: Any) -> None:
    for host in ("127.0.0.1:8080", "localhost:8080", "[::1]:8080", "localhost"):
        assert client.get("/api/flights", headers={"host": host}).status_code == 200, host
    for host in ("evil.example:8080", "192.168.1.5", "", "127.0.0.1.evil.example"):
        assert client.get("/api/flights", headers={"host": host}).status_code == 421, host


def basic(password: str, user: str = "pilot") -> dict[str, str]:
    token = base64.b64encode(f"{user}:{password}".encode()).decode()
    return {"authorization": f"Basic {token}"}


def test_a_password_guards_every_route(make_client: Callable[..., Any], log_dir: Path) -> None:
    secret = "correct horse battery"
    client = make_client(host="0.0.0.0", password=secret)
    name = names(log_dir)[0]
    for path in ("/", "/static/live.js", "/api/flights", "/api/events", f"/api/flights/{name}/csv"):
        response = client.get(path)
        assert response.status_code == 401, path
        assert response.headers["www-authenticate"].startswith('Basic realm="Companion"')
    assert client.get("/api/flights", headers=basic("wrong password")).status_code == 401
    assert client.get("/api/flights", headers=basic(secret)).status_code == 200
    assert client.get("/api/flights", headers=basic(secret, user="")).status_code == 200
    assert client.get("/api/flights",
                      headers={"authorization": f"Bearer {secret}"}).status_code == 200
    assert client.get("/api/flights", headers={"authorization": "Basic !!!"}).status_code == 401
    # with a password, any host name may be used (the phone reaches the Pi by its address)
    assert client.get("/api/flights", headers={**basic(secret),
                                               "host": "192.168.4.1"}).status_code == 200
    page = client.get("/", headers=basic(secret)).text
    assert secret not in page and secret not in client.get("/api/flights",
                                                           headers=basic(secret)).text


def test_wrong_passwords_are_limited_per_address(make_client: Callable[..., Any]) -> None:
    secret = "correct horse battery"
    client = make_client(host="0.0.0.0", password=secret)
    for _ in range(MAX_FAILURES):
        assert client.get("/api/flights", headers=basic("guess")).status_code == 401
    blocked = client.get("/api/flights", headers=basic(secret))
    assert blocked.status_code == 429 and int(blocked.headers["retry-after"]) > 0


def test_password_comparison_is_constant_time_on_digests() -> None:
    from companion_core.web import guard

    source = Path(guard.__file__).read_text()
    assert "hmac.compare_digest(_digest(offered), self._digest)" in source
    assert guard.offered_secret("Basic " + base64.b64encode(b"u:p:q").decode()) == b"p:q"
    assert guard.offered_secret("Bearer  tok ") == b"tok"
    assert guard.offered_secret("Digest x") is None


def test_every_response_carries_the_security_headers(client: Any) -> None:
    for path in ("/", "/api/flights", "/nothing-here"):
        headers = client.get(path).headers
        policy = headers["content-security-policy"]
        assert "script-src 'self'" in policy and "frame-ancestors 'none'" in policy
        assert headers["x-content-type-options"] == "nosniff"
        assert headers["referrer-policy"] == "no-referrer"
    assert client.get("/api/flights").headers["cache-control"] == "no-store"


def test_pages_use_no_inline_script_or_style() -> None:
    static = Path(__file__).resolve().parents[2] / "companion_core" / "web" / "static"
    for page in static.glob("*.html"):
        text = page.read_text()
        assert "<script>" not in text and " style=" not in text and "<style" not in text
        assert " on" not in text.replace(" one", "")  # no onclick= and the like


def test_simulated_logs_of_the_sim_subdirectory_are_served_apart(
    client: Any, log_dir: Path, status_path: Path, tmp_path: Path
) -> None:
    sim = log_dir / "sim"
    sim.mkdir()
    stem = names(log_dir)[0]
    for suffix in (".csv", ".json"):  # the same index and name as a real flight
        (sim / f"{stem}{suffix}").write_bytes((log_dir / f"{stem}{suffix}").read_bytes()
                                              .replace(b"21.", b"22."))
    rows = {r["name"]: r for r in client.get("/api/flights").json()["flights"]}
    assert {stem, f"sim-{stem}"} <= set(rows)
    assert rows[f"sim-{stem}"]["path"] == f"{stem}.csv"
    response = client.get(f"/api/flights/sim-{stem}/csv")
    assert response.content == (sim / f"{stem}.csv").read_bytes() != (
        log_dir / f"{stem}.csv").read_bytes()
    assert f'filename="{stem}.csv"' in response.headers["content-disposition"]
    assert client.get(f"/api/flights/sim-{stem}").json()["log"]["name"] == f"sim-{stem}"
    assert client.get(f"/flights/sim-{stem}").status_code == 200
    assert client.get("/api/flights/sim-sim-" + stem).status_code == 404
    # the live page links the file being written to its flight, wherever it is written
    for directory, expected in ((sim, f"sim-{stem}"), (log_dir, stem), (tmp_path, None)):
        document = status_document()
        document["log"].update(directory=str(directory), file=f"{stem}.csv")
        status_path.write_text(json.dumps(document))
        assert client.get("/api/status").json()["flight"] == expected


def test_a_symlinked_sim_subdirectory_is_not_served(client: Any, log_dir: Path,
                                                    tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    stem = names(log_dir)[0]
    (elsewhere / f"{stem}.csv").write_bytes((log_dir / f"{stem}.csv").read_bytes())
    (log_dir / "sim").symlink_to(elsewhere)
    listed = [r["name"] for r in client.get("/api/flights").json()["flights"]]
    assert f"sim-{stem}" not in listed
    assert client.get(f"/api/flights/sim-{stem}/csv").status_code == 404


def test_an_unreadable_log_is_a_specific_error_not_a_crash(client: Any, log_dir: Path) -> None:
    # a card that failed mid-write: the CSV's header is garbage; its sidecar is still there
    name = names(log_dir)[0]
    csv_path = log_dir / f"{name}.csv"
    os.chmod(csv_path, 0o644)
    csv_path.write_bytes(b"\x00\xff not a log header\n1;2;3\n")
    for path in (f"/api/flights/{name}", f"/api/flights/{name}/series",
                 f"/api/flights/{name}/parquet"):
        response = client.get(path)
        assert response.status_code == 422, path
        assert response.headers["cache-control"] == "no-store"
        assert f"{name}.csv" in response.json()["error"], path
    # the other flight is served as before
    assert client.get(f"/api/flights/{names(log_dir)[1]}").status_code == 200


def test_parquet_without_pyarrow_says_which_extra_to_install(
    client: Any, log_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    before = sorted(p.name for p in log_dir.iterdir())
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # `import pyarrow` fails as if absent
    response = client.get(f"/api/flights/{names(log_dir)[0]}/parquet")
    assert response.status_code == 501
    assert "pyarrow" in response.json()["error"]
    assert sorted(p.name for p in log_dir.iterdir()) == before
