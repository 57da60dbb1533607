"""`companion logs list` and `show` as a user runs them: JSON schema, the table, missing and
repaired sidecars, the default directory, exit statuses, and no heavy imports."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from companion_core.cli import app
from companion_core.config import load_config
from companion_core.sinks.csv import CsvSink

runner = CliRunner()

LIST_KEYS = {
    "index": int, "file": str, "path": str, "source": str, "sidecar": (str, type(None)),
    "sidecar_problem": (str, type(None)), "status": str, "finished": bool, "live": bool,
    "simulated": bool,
    "repaired": (dict, type(None)), "started_utc": (str, type(None)),
    "ended_utc": (str, type(None)), "start_reason": (str, type(None)),
    "end_reason": (str, type(None)), "clock_source": str,
    "clock_synchronized": (bool, type(None)), "duration_s": (float, type(None)),
    "rows": (int, type(None)), "size_bytes": int, "sidecar_bytes": (int, type(None)),
    "rate_hz": (float, type(None)), "vehicle": (dict, type(None)), "vehicle_text": str,
    "sensors": list, "columns": int, "notes": list, "error": type(None),
}


def listing(directory: Path) -> dict[str, Any]:
    result = runner.invoke(app, ["logs", "list", "--dir", str(directory), "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def damage(kit: Any, directory: Path) -> None:
    """Log 2 is cut by a power loss and repaired at the next start; then log 1 loses its
    sidecar (before the repair, the repair would have rebuilt it)."""
    two = directory / "00002_20261213-103023.csv"
    sidecar = json.loads(two.with_suffix(".json").read_text())
    for path in (two, two.with_suffix(".json")):
        kit.make_writable(path)
    two.with_suffix(".json").write_text(json.dumps({**sidecar, "finished": False}))
    with two.open("ab") as handle:
        handle.write(b"3.000;2026-12-13T10:30:26")
    settings = load_config(overrides={"log.directory": str(directory), "log.min_free": 0},
                           environ={}).settings
    assert len(CsvSink(settings.log).recover()) == 1
    (directory / "00001_20261213-103000.json").unlink()


def test_list_json_schema(flight_dir: Path) -> None:
    doc = listing(flight_dir)
    assert doc["schema"] == 1 and doc["directory"] == str(flight_dir)
    assert [e["index"] for e in doc["logs"]] == [1, 2]
    for entry in doc["logs"]:
        assert set(entry) == set(LIST_KEYS)
        for key, kind in LIST_KEYS.items():
            assert isinstance(entry[key], kind), (key, entry[key])
        assert entry["status"] == "finished" and entry["source"] == "sidecar"
        for sensor in entry["sensors"]:
            assert set(sensor) == {"group", "plugin", "chip", "bus", "address", "serial",
                                   "health", "faults"}
    assert doc["logs"][0]["rows"] == 200 and doc["logs"][1]["rows"] == 30


def test_a_missing_sidecar_and_a_repaired_log_are_listed_for_what_they_are(
    kit: Any, logs: Path
) -> None:
    damage(kit, logs)
    one, two = listing(logs)["logs"]
    assert one["source"] == "csv" and one["sidecar_problem"] == "missing"
    assert one["sidecar"] is None and one["rows"] == 200 and one["status"] == "finished"
    assert two["status"] == "repaired" and two["finished"] is True
    assert two["repaired"]["truncated_bytes"] == len(b"3.000;2026-12-13T10:30:26")
    assert two["rows"] == 30
    result = runner.invoke(app, ["logs", "list", "--dir", str(logs)])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == f"2 logs in {logs}"
    assert lines[1].split()[:3] == ["#", "start", "(UTC)"]
    row_one, row_two = lines[2:]
    assert "sidecar missing: read from the CSV" in row_one and "unknown" in row_one
    assert "repaired" in row_two and "torn line of 25 bytes cut" in row_two
    assert "ARDUPILOTMEGA GROUND_ROVER" in row_two and "shtc3, tmp117" in row_two


def test_list_marks_an_unreadable_file(logs: Path) -> None:
    (logs / "00003_20261213-110000.csv").write_text("not a log\n")
    entry = listing(logs)["logs"][-1]
    assert entry["status"] == "unreadable" and "not a Companion log" in entry["error"]


def test_list_uses_the_configured_directory(flight_dir: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("COMPANION_LOG__DIRECTORY", str(flight_dir))
    monkeypatch.delenv("COMPANION_CONFIG", raising=False)
    result = runner.invoke(app, ["logs", "list", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["directory"] == str(flight_dir)


def test_list_exit_statuses(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    result = runner.invoke(app, ["logs", "list", "--dir", str(empty)])
    assert result.exit_code == 0 and result.stdout.startswith(f"no logs in {empty}")
    missing = runner.invoke(app, ["logs", "list", "--dir", str(tmp_path / "nope")])
    assert missing.exit_code == 1 and "does not exist" in missing.output
    bad = tmp_path / "bad.toml"
    bad.write_text("[log]\nrate = -1\n")
    config = runner.invoke(app, ["logs", "list", "--config", str(bad)])
    assert config.exit_code == 2 and "log.rate" in config.output and "--log-dir" in config.output


def test_show_text_names_every_gap(flight_dir: Path) -> None:
    result = runner.invoke(app, ["logs", "show", "1", "--dir", str(flight_dir)])
    assert result.exit_code == 0, result.output
    text = result.stdout
    assert text.startswith("00001_20261213-103000.csv (finished)")
    assert "states    armed 170 rows (85.0%), link_lost 30 rows (15.0%)" in text
    assert "  link lost: 1\n    4.0 s to 7.0 s (3.0 s, 30 rows)" in text
    assert "shtc3: no data, " in text
    assert "VFR_HUD.alt (m): empty 12.0 s to 13.0 s (1.0 s, 10 rows)" in text
    assert "SYS_STATUS (every field): empty 18.0 s to the end" in text
    assert "missing rows: none" in text
    row = next(line for line in text.splitlines() if line.startswith("tmp117.temperature"))
    assert row.split()[3:6] == ["21", "21", "21"]


def test_show_by_path_and_json(flight_dir: Path) -> None:
    path = flight_dir / "00002_20261213-103023.csv"
    result = runner.invoke(app, ["logs", "show", str(path), "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["schema"] == 1 and doc["log"]["index"] == 2 and doc["rows"] == 30


def test_show_an_unknown_log_exits_2(flight_dir: Path) -> None:
    result = runner.invoke(app, ["logs", "show", "7", "--dir", str(flight_dir)])
    assert result.exit_code == 2
    assert "no log with index 7" in result.output and "indexes 1 to 2" in result.output


HEAVY = ("matplotlib", "pyarrow", "numpy", "pandas")


def run_child(directory: Path, command: str, *, pyarrow: bool, min_bytes: int | None = None
              ) -> tuple[str, list[str], bool]:
    """`companion logs <command> 1 --json` in a fresh interpreter: its output, the heavy
    modules it imported, and whether the summary went through pyarrow. ``pyarrow=False``
    makes pyarrow unimportable (an installation without the parquet extra); ``min_bytes``
    replaces stats.ARROW_MIN_BYTES."""
    args = ["logs", command, "--dir", str(directory), "--json"] + (["1"] if command == "show"
                                                                    else [])
    code = (
        "import sys\n"
        + ("" if pyarrow else "sys.modules['pyarrow'] = None  # ImportError on import\n")
        + "from companion_core.cli import app\n"
        "from companion_core.logs import stats\n"
        + ("" if min_bytes is None else f"stats.ARROW_MIN_BYTES = {min_bytes}\n")
        + "through = []\n"
        "fallback = stats._through_arrow\n"
        "stats._through_arrow = lambda info: through.append(fallback(info)) or through[-1]\n"
        "try:\n"
        f"    app({args!r})\n"
        "except SystemExit as exc:\n"
        "    assert not exc.code, exc.code\n"
        f"print('HEAVY', [m for m in {HEAVY!r} if sys.modules.get(m) is not None])\n"
        "print('ARROW', any(s is not None for s in through))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    *output, heavy, arrow = done.stdout.splitlines()
    assert heavy.startswith("HEAVY ") and arrow.startswith("ARROW ")
    return "\n".join(output), eval(heavy.removeprefix("HEAVY ")), arrow == "ARROW True"


def test_list_and_show_never_import_matplotlib_or_pyarrow_without_the_extra(
    flight_dir: Path
) -> None:
    """Without pyarrow (the parquet extra) nothing heavy is imported, whatever the log's size
    (ARROW_MIN_BYTES 0: every log would be worth reading with pyarrow)."""
    for command in ("list", "show"):
        output, heavy, arrow = run_child(flight_dir, command, pyarrow=False, min_bytes=0)
        assert heavy == [] and not arrow and json.loads(output)["schema"] == 1


def test_show_imports_pyarrow_only_for_a_log_worth_it_and_never_matplotlib(
    flight_dir: Path
) -> None:
    plain, heavy, arrow = run_child(flight_dir, "show", pyarrow=False)
    assert heavy == [] and not arrow
    # the flight is smaller than ARROW_MIN_BYTES: pyarrow's import would cost more than it
    # saves, and `logs list` never summarizes
    for command in ("list", "show"):
        _, heavy, arrow = run_child(flight_dir, command, pyarrow=True)
        assert heavy == [] and not arrow
    # a log worth it: read through pyarrow (and numpy), the same document
    output, heavy, arrow = run_child(flight_dir, "show", pyarrow=True, min_bytes=0)
    assert arrow and heavy == ["pyarrow", "numpy"]
    assert json.loads(output) == json.loads(plain)
