"""The regression gate: the figures that do not depend on the machine's load, against their
targets with a generous margin, in well under a minute (``tests/benchmarks/test_gate.py`` runs
it with ``--check``, so the test suite fails when one drifts).

Load-independent figures only, never a wall-clock window:

* **wake-ups per second** of `companion log` at the defaults (six emulated sensors, the rover
  over a pty at 115200 baud from ``companion sim-vehicle`` in its own process, rows at 5 Hz, the
  status file on tmpfs as ``/run`` is on a Raspberry Pi): the voluntary context switches of
  every thread (``/proc/<pid>/task/*/status``) per second, whole process and per thread. A wake-up
  is a thread blocking and being woken; a busy machine preempts threads (involuntary switches,
  not counted) but does not make them sleep more often;
* **peak RSS** (``VmHWM``) of the same process (Companion's modules byte-compiled first, as
  an installed service's are: :func:`common.compile_sources`);
* **CPU per message** from a fixed synthetic tlog, as ratios to pymavlink's raw
  ``parse_buffer`` of the same bytes in the same run (thread CPU time, repetitions
  interleaved, median of the paired ratios): the live receive path (``MavlinkSource.feed``:
  framing, decoding, the latest-value table) and the whole of ``companion convert`` (source,
  rows, CSV, sidecars). A loaded machine slows both sides of a ratio alike.

Each limit is the target times the margin stated in ``LIMITS``; a change that doubles one of
these costs lands beyond it. ``--check`` exits 1 when a figure is past its limit.

    .venv/bin/python benchmarks/gate.py --check     # about 30 s
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a file: make the `benchmarks` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common
from benchmarks.ingest import packets_of


@dataclasses.dataclass(frozen=True)
class Limit:
    """``figure <= target * margin`` passes."""

    target: float
    margin: float
    unit: str
    what: str

    @property
    def limit(self) -> float:
        return self.target * self.margin


LIMITS: dict[str, Limit] = {
    "wakeups_per_s": Limit(25.0, 1.4, "/s", "wake-ups of the whole service process"),
    "wakeups_per_s.row-loop": Limit(5.0, 1.6, "/s", "row loop: one per row"),
    "wakeups_per_s.mavlink": Limit(5.0, 1.6, "/s", "MAVLink receive thread: one read per row"),
    "wakeups_per_s.companion-bus-1": Limit(4.0, 1.6, "/s",
                                           "bus worker: the sensors' shared wake-ups"),
    "wakeups_per_s.companion-write": Limit(5.0, 1.6, "/s",
                                           "writer: one per fsync, and the fsync's own waits"),
    "peak_rss_mib": Limit(45.0, 1.25, " MiB", "peak RSS of the service process"),
    "ingest_cpu_ratio": Limit(1.15, 1.5, "x",
                              "CPU per message, live receive path / raw parse_buffer"),
    "convert_cpu_ratio": Limit(1.0, 1.5, "x",
                               "CPU per message, companion convert / raw parse_buffer"),
}
"""Targets (docs/performance.md) and margins. Threads waking less than twice a second (the
status publisher) count in the total only: at that rate one wake-up more is noise."""

THREAD_NAMES = {"row-loop": "row-loop", "mavlink": "mavlink", "companion-bus-1": "companion-bus-1",
                "companion-write": "companion-writer", "status-publishe": "status-publisher"}
"""Kernel thread names (15 characters at most) -> the threads' names in Python."""

CHUNK = 4096


# --- the service --------------------------------------------------------------------------------


def service_figures(warmup: float, window: float, patches: Sequence[str] = (),
                    env: dict[str, str] | None = None) -> dict[str, Any]:
    """Wake-ups per second (total and per thread) and peak RSS of `companion log`
    (``patches``: what-if constants, ``MODULE:NAME=VALUE``, see :mod:`benchmarks.service`;
    ``env``: more environment, e.g. settings ``COMPANION_LOG__RATE``)."""
    with common.temporary_directory("companion-gate-") as log_dir, \
            common.runtime_directory() as runtime, \
            common.SimProcess() as sim:
        command = common.service_command(autopilot=sim.connection, log_dir=log_dir,
                                         duration=120.0, patches=patches)
        proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True,
                                env=common.child_env(RUNTIME_DIRECTORY=runtime, **(env or {})),
                                cwd=common.ROOT)
        try:
            started = time.monotonic()
            while not common.has_first_row(log_dir):
                if proc.poll() is not None:
                    raise RuntimeError(f"companion log exited with {proc.returncode}: "
                                       f"{proc.stderr.read()[-1500:] if proc.stderr else ''}")
                if time.monotonic() - started > 90.0:  # a bound for a broken start, not a speed
                    raise RuntimeError("companion log wrote no row within 90 s")
                time.sleep(0.05)
            first_row = time.monotonic() - started
            time.sleep(warmup)
            before, t0 = common.thread_switches(proc.pid), time.monotonic()
            time.sleep(window)
            after, t1 = common.thread_switches(proc.pid), time.monotonic()
            memory = common.memory_kib(proc.pid)
        finally:
            common.stop_process(proc)
            if proc.stderr is not None:
                proc.stderr.close()
    seconds = t1 - t0
    threads: dict[str, float] = {}
    for tid, (name, count) in after.items():
        if tid in before:
            key = common.thread_key(name)
            threads[key] = threads.get(key, 0.0) + (count - before[tid][1]) / seconds
    return {"wakeups_per_s": sum(threads.values()), "threads": threads,
            "peak_rss_mib": memory.get("VmHWM", 0) / 1024, "rss_mib": memory.get("VmRSS", 0) / 1024,
            "window_s": seconds, "first_row_s": first_row}


# --- ingest -------------------------------------------------------------------------------------


STREAMS = {"ATTITUDE": 50.0, "RAW_IMU": 50.0, "VFR_HUD": 10.0, "GPS_RAW_INT": 10.0,
           "GLOBAL_POSITION_INT": 10.0, "SYS_STATUS": 10.0, "RC_CHANNELS": 10.0, "AHRS": 10.0,
           "SERVO_OUTPUT_RAW": 10.0, "SCALED_PRESSURE": 10.0, "BATTERY_STATUS": 10.0}
"""The reference stream of docs/performance.md (table 8): 182 messages a second."""


def fixed_tlog(path: Path, seconds: float) -> Path:
    """A synthetic flight on simulated time: the same bytes on every machine and run."""
    from companion_core.sim.recording import record_tlog

    return record_tlog(path, seconds, armed_schedule="disarmed:5,armed", default_streams=STREAMS,
                       components=["gcs"], seed=7)


def _cpu(function: Any) -> float:
    start = time.thread_time()
    function()
    return time.thread_time() - start


def ingest_figures(tlog: Path, scratch: Path, repeat: int) -> dict[str, Any]:
    """CPU seconds per message of the live receive path and of a conversion, as paired ratios
    to raw ``parse_buffer`` over the same bytes."""
    from companion_core.config import load_config
    from companion_core.convert import convert_tlog
    from companion_core.registry import load_registry
    from companion_core.telemetry.mavlink import MavlinkSource
    from companion_core.telemetry.mavlink.columns import dialect_module

    data = b"".join(packets_of(tlog))
    chunks = [data[i:i + CHUNK] for i in range(0, len(data), CHUNK)]
    dialect = dialect_module("ardupilotmega", 2)
    registry = load_registry()
    counts: dict[str, int] = {}

    def raw() -> None:
        parser = dialect.MAVLink(None)
        parser.robust_parsing = True
        counts["raw"] = sum(len(parser.parse_buffer(chunk) or ()) for chunk in chunks)

    def live() -> None:
        source = MavlinkSource({"connection": str(tlog), "frame": "rover"})
        frames = 0
        for index, chunk in enumerate(chunks):
            frames += source.feed(chunk, index * 0.02)
            if index % 10 == 0:
                source.snapshot()  # the row loop's side, about once per row at 5 Hz
        counts["live"] = frames

    def convert(index: list[int] = [0]) -> None:  # noqa: B006 (a counter of runs)
        index[0] += 1
        directory = scratch / f"convert-{index[0]}"
        settings = load_config(overrides={"log.directory": str(directory), "log.min_free": 0},
                               environ={}).settings
        counts["convert"] = convert_tlog(tlog, settings, registry).frames

    for function in (raw, live, convert):
        function()  # unmeasured: first imports (compiled from source without bytecode), caches
    runs: dict[str, list[float]] = {"raw": [], "live": [], "convert": []}
    for _ in range(repeat):  # interleaved: a drift of the machine hits all three alike
        for name, function in (("raw", raw), ("live", live), ("convert", convert)):
            runs[name].append(_cpu(function))
    if not counts["raw"] == counts["live"] == counts["convert"]:
        raise RuntimeError(f"the readers disagree on the number of frames: {counts}")
    pairs = list(zip(runs["raw"], runs["live"], runs["convert"], strict=True))
    return {
        "messages": counts["raw"],
        "cpu_s": {name: common.summary(values) for name, values in runs.items()},
        "ingest_cpu_ratio": common.median([live / raw for raw, live, _ in pairs]),
        "convert_cpu_ratio": common.median([conv / raw for raw, _, conv in pairs]),
        "us_per_message_raw": 1e6 * common.median(runs["raw"]) / counts["raw"],
    }


# --- verdicts -----------------------------------------------------------------------------------


def verdicts(figures: dict[str, float]) -> list[dict[str, Any]]:
    """One entry per limited figure present: its value, target, margin, limit and verdict."""
    out = []
    for key, limit in LIMITS.items():
        if key not in figures:
            continue
        value = figures[key]
        out.append({"figure": key, "what": limit.what, "value": value, "target": limit.target,
                    "margin": limit.margin, "limit": limit.limit, "unit": limit.unit,
                    "passed": value <= limit.limit})
    return out


def flatten(service: dict[str, Any], ingest: dict[str, Any]) -> dict[str, float]:
    figures = {"wakeups_per_s": service["wakeups_per_s"], "peak_rss_mib": service["peak_rss_mib"],
               "ingest_cpu_ratio": ingest["ingest_cpu_ratio"],
               "convert_cpu_ratio": ingest["convert_cpu_ratio"]}
    for thread, rate in service["threads"].items():
        figures[f"wakeups_per_s.{thread}"] = rate
    return figures


def _extra(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--check", action="store_true",
                        help="exit 1 when a figure is past its limit")
    parser.add_argument("--patch", action="append", default=[], metavar="MODULE:NAME=VALUE",
                        help="set a constant of the service first (to see the gate catch a "
                        "change), e.g. companion_core.runner.buses:MAX_SLEEP=0.1")


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.arguments("The regression gate: load-independent figures against their "
                            "targets", argv, _extra)
    logging.getLogger("companion").setLevel(logging.ERROR)
    repeat = args.repeat or (3 if args.quick else 5)
    warmup, window = (1.0, 3.0) if args.quick else (3.0, 10.0)
    started = time.monotonic()
    common.compile_sources()  # the service starts as an installed one: bytecode compiled
    service = service_figures(warmup, window, args.patch)
    with tempfile.TemporaryDirectory(prefix="companion-gate-ingest-") as name:
        scratch = Path(name)
        tlog = fixed_tlog(scratch / "flight.tlog", 30.0 if args.quick else 60.0)
        ingest = ingest_figures(tlog, scratch, repeat)
    figures = flatten(service, ingest)
    results = verdicts(figures)
    common.print_table(
        f"Regression gate (load average {os.getloadavg()[0]:.1f}), "
        f"{time.monotonic() - started:.0f} s",
        ["figure", "value", "target", "margin", "limit", "verdict"],
        [[r["figure"], f"{r['value']:.3g}{r['unit']}", f"{r['target']:g}{r['unit']}",
          f"x{r['margin']:g}", f"{r['limit']:.3g}{r['unit']}",
          "ok" if r["passed"] else "FAILED"] for r in results])
    print(f"\nnot gated (wall-clock): first row {service['first_row_s']:.2f} s after start; "
          f"status thread {service['threads'].get('status-publishe', 0):.1f} wake-ups/s")
    failed = [r["figure"] for r in results if not r["passed"]]
    data = {"repeat": repeat, "warmup_s": warmup, "window_s": window, "service": service,
            "ingest": ingest, "verdicts": results, "failed": failed,
            "limits": {k: dataclasses.asdict(v) for k, v in LIMITS.items()}}
    common.write_results("gate", args, data)
    if args.check and failed:
        print(f"\nFAILED: {', '.join(failed)} past the limit", file=sys.stderr)
        raise SystemExit(1)
    return data


if __name__ == "__main__":
    main()
