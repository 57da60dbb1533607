"""Benchmark 11: the budget of a Raspberry Pi Zero 2: CPU, wake-ups and peak RSS of
`companion log` at the defaults, against bare pymavlink readers of the same stream in the same
run (an x86 core here is roughly ten times a Pi Zero 2 core).

Every scenario is a fresh process; the simulated rover (``companion sim-vehicle --pty``,
armed) is its own process, so its cost is not counted. Measured over a window after start-up
from /proc: CPU (every thread's time on a CPU, ``/proc/<pid>/task/*/schedstat``, in
nanoseconds; utime + stime in 10 ms ticks is kept beside it as ``cores_ticks``), wake-ups
(voluntary context switches of every thread, ``/proc/<pid>/task/*/status``) and peak RSS
(``VmHWM``). The service's status file is on tmpfs, as ``/run`` is on a Raspberry Pi;
Companion's modules are byte-compiled first, as an installed service's are.

* ``service``: six emulated sensors + the rover at 115200 baud, rows at 5 Hz;
* ``service_mavlink_only``: the same on an emulated bus with no chip on it;
* ``service_no_link``: the six sensors, no MAVLink source;
* ``batch_reader``: the floor of a pymavlink reader (:mod:`benchmarks.bare_reader`, nothing of
  Companion imported): sleep 20 ms, read what arrived, ``parse_buffer`` (after asking for the
  rover profile's streams, as the service does);
* ``recv_match_reader``: ``mavutil`` ``recv_match(blocking=True)``, the usual pymavlink loop;
* ``service_921600_8x`` / ``batch_reader_921600_8x``: the link at 921600 baud with every
  stream of the profile at eight times its rate;
* ``replay_recorded``: `companion log` replaying a tlog of the rover stream at its recorded pace
  (``replay = "recorded"``), with the six sensors: it should cost what ``service`` costs;
* the emulated chips' own memory: RSS growth per simulated hour of reading them (in this
  process, on a simulated clock: :func:`emulator_growth`).

Repetitions are interleaved so that a drift of the machine hits every scenario alike; the
ratios (to ``batch_reader`` at the same link speed) are what to compare across machines.

    .venv/bin/python benchmarks/budget.py          # about 18 minutes
    .venv/bin/python benchmarks/budget.py --quick  # a few seconds, figures meaningless
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a file: make the `benchmarks` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common

TARGETS = {"service": 0.010, "service_921600_8x": 0.020}
"""CPU targets, in cores (1 % of one core at 115200 baud, 2 % at 921600 with the 8x stream)."""
MAVLINK_ONLY_RATIO = 1.2
"""The MAVLink-only service at most this many times the bare batch reader."""
WAKEUPS_TARGET = 25.0
PEAK_RSS_TARGET_MIB = 45.0
SCALE_8X = 8.0


def rover_plan(scale: float) -> dict[str, float]:
    """The rover profile's requested streams at ``scale`` times their rates."""
    from companion_core.telemetry.mavlink.profiles import NOT_REQUESTED, stream_plan

    return {name: rate * scale for name, rate in stream_plan("rover").items()
            if name not in NOT_REQUESTED and rate > 0}


# --- scenarios ------------------------------------------------------------------------------------


def _mavlink_env(baud: int, scale: float) -> dict[str, str]:
    env = {"COMPANION_MAVLINK__BAUD": str(baud)}
    if scale != 1.0:
        env["COMPANION_MAVLINK__MESSAGES"] = json.dumps(rover_plan(scale))
    return env


SCENARIOS: dict[str, dict[str, Any]] = {
    "service": {"kind": "service", "sensors": 6, "baud": 115200, "scale": 1.0},
    "service_mavlink_only": {"kind": "service", "sensors": 0, "baud": 115200, "scale": 1.0},
    "service_no_link": {"kind": "service", "sensors": 6, "baud": 0, "scale": 1.0},
    "batch_reader": {"kind": "batch", "baud": 115200, "scale": 1.0},
    "recv_match_reader": {"kind": "recv_match", "baud": 115200, "scale": 1.0},
    "service_921600_8x": {"kind": "service", "sensors": 6, "baud": 921600, "scale": SCALE_8X},
    "batch_reader_921600_8x": {"kind": "batch", "baud": 921600, "scale": SCALE_8X},
    "replay_recorded": {"kind": "replay", "sensors": 6, "baud": 115200, "scale": 1.0},
}
BASELINES = {"service": "batch_reader", "service_mavlink_only": "batch_reader",
             "service_no_link": "batch_reader", "recv_match_reader": "batch_reader",
             "service_921600_8x": "batch_reader_921600_8x", "replay_recorded": "service"}
QUICK = ("service", "batch_reader")


def _command(spec: dict[str, Any], log_dir: Path, duration: float, connection: str
             ) -> list[str]:
    if spec["kind"] in ("batch", "recv_match"):
        return [common.PYTHON, "-m", "benchmarks.bare_reader", spec["kind"], connection,
                str(spec["baud"]), json.dumps(rover_plan(spec["scale"])), f"{duration:g}"]
    autopilot = "none" if not spec["baud"] else connection
    return common.service_command(autopilot=autopilot, log_dir=log_dir, duration=duration,
                                  sensors=spec["sensors"])


def run_scenario(name: str, warmup: float, window: float, tlog: Path) -> dict[str, Any]:
    """One repetition of scenario ``name``."""
    spec = SCENARIOS[name]
    duration = warmup + window + 30.0
    with common.temporary_directory("companion-bench-budget-") as log_dir, \
            common.runtime_directory() as runtime:
        sim = None
        connection = str(tlog)
        # the status file on tmpfs, as /run is on a Raspberry Pi
        env: dict[str, str] = {"RUNTIME_DIRECTORY": runtime}
        if spec["kind"] == "replay":
            env["COMPANION_MAVLINK__REPLAY"] = "recorded"
        elif spec["baud"]:
            sim = common.SimProcess(baud=spec["baud"]).__enter__()
            connection = sim.connection
            env.update(_mavlink_env(spec["baud"], spec["scale"]))
        try:
            proc = subprocess.Popen(_command(spec, log_dir, duration, connection),
                                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                    env=common.child_env(**env), cwd=common.ROOT)
            try:
                started = time.monotonic()
                while spec["kind"] in ("service", "replay") and not common.has_first_row(log_dir):
                    # measured once it logs: a loaded machine may take long to start it
                    if proc.poll() is not None or time.monotonic() - started > 90.0:
                        raise RuntimeError(f"{name} wrote no row (exit status {proc.poll()})")
                    time.sleep(0.05)
                time.sleep(warmup)
                if proc.poll() is not None:
                    raise RuntimeError(f"{name} exited with {proc.returncode} before measuring")
                pid = proc.pid
                c0, n0, s0, t0 = (common.cpu_seconds(pid), common.thread_cpu_ns(pid),
                                  common.thread_switches(pid), time.monotonic())
                time.sleep(window)
                c1, n1, s1, t1 = (common.cpu_seconds(pid), common.thread_cpu_ns(pid),
                                  common.thread_switches(pid), time.monotonic())
                memory = common.memory_kib(proc.pid)
            finally:
                common.stop_process(proc)
        finally:
            if sim is not None:
                sim.__exit__()
    seconds = t1 - t0
    wakeups = sum(count - s0[tid][1] for tid, (_, count) in s1.items() if tid in s0)
    threads: dict[str, float] = {}  # by name: the MAVLink thread's names its port
    for tid, (name, ns) in n1.items():
        if tid in n0:
            key = common.thread_key(name)
            threads[key] = threads.get(key, 0.0) + (ns - n0[tid][1]) / 1e9 / seconds
    return {"cores": sum(threads.values()),
            "cores_ticks": (c1 - c0) / seconds,
            "thread_cores": threads,
            "wakeups_per_s": wakeups / seconds,
            "peak_rss_mib": memory.get("VmHWM", 0) / 1024, "window_s": seconds}


def emulator_growth(mpr_period: float | None, hours: float = 1.0) -> dict[str, float]:
    """RSS of this process after the six emulated chips were read for 10 simulated minutes, and
    its growth over each of the two ``hours`` after (every chip at its driver's default period,
    the MPR at ``mpr_period`` when given), on a simulated clock: what ``companion log --sim``
    keeps of the chips' traffic (their records are :class:`~companion_core.emulation.history.
    History`, cut to the newest entries)."""
    import gc

    from companion_core.clock import SimClock
    from companion_core.emulation.simulated import simulated_bus
    from companion_core.registry import load_registry

    registry = load_registry()
    clock = SimClock(0.0)
    bus = simulated_bus(registry, clock=clock, seed=1)  # the chips of `companion log --sim`
    clock.advance(2.0)  # powered up
    drivers: list[list[Any]] = []
    for address, chip in bus.chips.items():
        cls = registry.sensor(chip.sensor)
        driver = cls(bus, address, cls.Options())
        driver.open()
        period = mpr_period if mpr_period and cls.name == "mpr" else cls.default_period
        drivers.append([driver, period, 0.0])
    step = min(entry[1] for entry in drivers)

    def run(seconds: float) -> float:
        end = clock.monotonic() + seconds
        while clock.monotonic() < end:
            now = clock.monotonic()
            for entry in drivers:
                if now >= entry[2]:
                    entry[0].read()
                    entry[2] = now + entry[1]
            clock.advance(step)
        gc.collect()
        return common.memory_kib(os.getpid())["VmRSS"] / 1024

    start = run(600.0)
    first = run(3600.0 * hours)
    second = run(3600.0 * hours)
    return {"mpr_period_s": next(e[1] for e in drivers if e[0].name == "mpr"),
            "rss_mib": start, "first_hour_mib": first - start, "second_hour_mib": second - first}


def record_rover_tlog(path: Path, seconds: float) -> Path:
    """A tlog of the armed rover's profile streams, on simulated time."""
    from companion_core.sim.recording import record_tlog

    # the simulator sends its own heartbeats (armed): the plan holds the requested streams only
    return record_tlog(path, seconds, armed_schedule="armed", default_streams=rover_plan(1.0),
                       seed=3)


def _extra(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenarios", default=None,
                        help=f"comma-separated subset of: {', '.join(SCENARIOS)}")
    parser.add_argument("--window", type=float, default=None, help="seconds measured")


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.arguments("CPU, wake-ups and peak RSS against bare pymavlink readers", argv,
                            _extra)
    repeat = args.repeat or (1 if args.quick else 3)
    warmup, window = (1.0, 1.0) if args.quick else (6.0, 30.0)
    window = args.window or window
    names = QUICK if args.quick else tuple(SCENARIOS)
    if args.scenarios:
        names = tuple(n.strip() for n in args.scenarios.split(","))
        unknown = sorted(set(names) - set(SCENARIOS))
        if unknown:
            raise SystemExit(f"--scenarios: unknown {unknown}; choose from {', '.join(SCENARIOS)}")
    runs: dict[str, list[dict[str, Any]]] = {n: [] for n in names}
    common.compile_sources()  # every process starts as an installed one: bytecode compiled
    with common.temporary_directory("companion-bench-budget-tlog-") as scratch:
        tlog = record_rover_tlog(scratch / "rover.tlog", warmup + window + 60.0)
        for _ in range(repeat):  # interleaved, so a drift of the machine hits every scenario
            for name in names:
                runs[name].append(run_scenario(name, warmup, window, tlog))
    results: dict[str, Any] = {}
    for name in names:
        results[name] = {key: common.summary([r[key] for r in runs[name]])
                         for key in ("cores", "cores_ticks", "wakeups_per_s", "peak_rss_mib")}
        threads = sorted({t for r in runs[name] for t in r["thread_cores"]})
        results[name]["thread_cores"] = {
            t: common.median([r["thread_cores"].get(t, 0.0) for r in runs[name]])
            for t in threads}
    rows = []
    for name in names:
        figures = results[name]
        base = BASELINES.get(name)
        # paired ratios: repetition k of a scenario against repetition k of its baseline
        pairs = [common.ratio(a["cores"], b["cores"]) for a, b in
                 zip(runs[name], runs.get(base, []), strict=False)]
        ratio = common.median([p for p in pairs if p is not None]) if base in runs else None
        figures["baseline"] = base if base in runs else None
        figures["cpu_ratio_to_baseline"] = ratio
        rows.append([name, f"{figures['cores']['median'] * 100:.2f} %",
                     f"{figures['wakeups_per_s']['median']:.1f}",
                     f"{figures['peak_rss_mib']['median']:.1f}",
                     "-" if ratio is None else f"{common.fmt(ratio)} ({base})"])
    common.print_table(
        f"CPU (% of one core), wake-ups/s, peak RSS; median of {repeat}, window {window:g} s",
        ["scenario", "CPU", "wake-ups/s", "peak RSS MiB", "CPU ratio (paired)"], rows)
    growth = [emulator_growth(None, 0.02 if args.quick else 1.0),
              emulator_growth(0.1, 0.02 if args.quick else 1.0)]
    common.print_table(
        "The emulated chips' memory: RSS growth per simulated hour, after 10 minutes",
        ["MPR period", "RSS MiB", "first hour", "second hour"],
        [[f"{g['mpr_period_s']:g} s", f"{g['rss_mib']:.1f}", f"+{g['first_hour_mib']:.1f} MiB",
          f"+{g['second_hour_mib']:.1f} MiB"] for g in growth])
    data = {"repeat": repeat, "warmup_s": warmup, "window_s": window,
            "emulator_growth": growth,
            "targets": {"cores": TARGETS, "mavlink_only_ratio": MAVLINK_ONLY_RATIO,
                        "wakeups_per_s": WAKEUPS_TARGET, "peak_rss_mib": PEAK_RSS_TARGET_MIB},
            "scenarios": results, "raw": runs}
    common.write_results("budget-subset" if args.scenarios else "budget", args, data)
    return data


if __name__ == "__main__":
    main()
