"""The regression gate runs with the suite: the load-independent figures (wake-ups per second,
peak RSS, CPU per message as a ratio to raw pymavlink) must stay within their stated margins.

The gate itself is ``benchmarks/gate.py`` (about 30 s); here it runs with ``--check`` once,
and its ingest measurement is shown to catch a doubled cost.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from benchmarks import common, gate
from companion_core.telemetry.mavlink import MavlinkSource

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("gate")
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gate.py"), "--check",
                           "--results-dir", str(out)], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    document = json.loads((out / "gate.json").read_text()) if (out / "gate.json").is_file() else {}
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return document


def test_every_figure_is_within_its_limit(result: dict[str, Any]) -> None:
    figures = {v["figure"]: v for v in result["verdicts"]}
    # the whole process, each of its busy threads, the memory and both CPU ratios are gated
    for key in ("wakeups_per_s", "wakeups_per_s.row-loop", "wakeups_per_s.mavlink",
                "wakeups_per_s.companion-bus-1", "wakeups_per_s.companion-write",
                "peak_rss_mib", "ingest_cpu_ratio", "convert_cpu_ratio"):
        assert key in figures, f"{key} was not measured"
        verdict = figures[key]
        assert verdict["passed"] and verdict["value"] <= verdict["target"] * verdict["margin"]
    assert result["failed"] == []
    # the figures are real measurements of a running service and of the parser
    assert result["service"]["window_s"] >= 5.0
    assert result["ingest"]["messages"] > 5000


def test_doubling_any_gated_figure_lands_past_its_limit(result: dict[str, Any]) -> None:
    # the margins are generous (a loaded machine stays inside them) but below 2: twice what
    # was measured is beyond every limit, so a change that doubles a cost fails the gate
    for verdict in result["verdicts"]:
        assert 1.2 <= verdict["margin"] < 2.0, verdict["figure"]
        assert 2 * verdict["value"] > verdict["limit"], verdict["figure"]


def test_a_service_waking_twice_as_often_fails_the_gate(result: dict[str, Any]) -> None:
    # rows at 10 Hz instead of 5: the row loop and the MAVLink reads aligned to it wake
    # twice as often, as a change that doubled their wake-ups would make them
    doubled = gate.service_figures(warmup=1.0, window=5.0, env={"COMPANION_LOG__RATE": "10"})
    figures = {f"wakeups_per_s.{k}": v for k, v in doubled["threads"].items()}
    verdicts = {v["figure"]: v for v in gate.verdicts(figures)}
    for key in ("wakeups_per_s.row-loop", "wakeups_per_s.mavlink"):
        assert not verdicts[key]["passed"], verdicts[key]
        honest = next(v for v in result["verdicts"] if v["figure"] == key)
        assert honest["passed"] and verdicts[key]["value"] > 1.6 * honest["value"]


def test_a_doubled_ingest_cost_is_past_the_limit(tmp_path: Path,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    tlog = gate.fixed_tlog(tmp_path / "flight.tlog", 10.0)
    honest = gate.ingest_figures(tlog, tmp_path, repeat=3)
    feed = MavlinkSource.feed

    def twice(self: MavlinkSource, data: bytes, now: float) -> int:
        # the same work done twice: the second parser's frames are thrown away
        spare = getattr(self, "_spare", None) or self._dialect.MAVLink(None)
        self._spare = spare
        spare.robust_parsing = True
        spare.parse_buffer(data)
        return feed(self, data, now)

    monkeypatch.setattr(MavlinkSource, "feed", twice)
    doubled = gate.ingest_figures(tlog, tmp_path, repeat=3)
    assert doubled["ingest_cpu_ratio"] > 1.6 * honest["ingest_cpu_ratio"]
    [honest_verdict] = gate.verdicts({"ingest_cpu_ratio": honest["ingest_cpu_ratio"]})
    [doubled_verdict] = gate.verdicts({"ingest_cpu_ratio": doubled["ingest_cpu_ratio"]})
    assert honest_verdict["passed"] and not doubled_verdict["passed"]


def test_the_measured_service_starts_from_compiled_bytecode() -> None:
    # as an installed service does: nothing of Companion is compiled at start, even with
    # PYTHONDONTWRITEBYTECODE set (the compiler's memory would count in the peak RSS)
    common.compile_sources()
    code = (
        "import sys\n"
        "compiled = []\n"
        "sys.addaudithook(lambda event, args: event == 'compile' and compiled.append(args[1]))\n"
        "import benchmarks.service, companion_core.cli.log, companion_core.runner.build\n"
        "from companion_core.registry import load_registry\n"
        "registry = load_registry()\n"
        f"print('COMPILED', [str(f) for f in compiled if str(f).startswith({str(ROOT)!r})])\n"
        "print('PLUGINS', len(registry.plugins))\n"
    )
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
    assert done.returncode == 0, done.stderr
    lines = dict(line.split(" ", 1) for line in done.stdout.splitlines() if " " in line)
    assert lines["COMPILED"] == "[]"
    assert int(lines["PLUGINS"]) >= 7  # the core and the six sensor plugins were imported
