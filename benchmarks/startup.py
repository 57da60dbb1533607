"""Benchmark 4: start-up, from starting the process to the first complete row on disk.

Measured from ``Popen`` to the moment a CSV in the log directory holds its header and one row
(polled every 5 ms), for:

* the service with **no autopilot** (the port is a pty nobody speaks on): it waits
  ``log.connect_grace`` for one (holding the rows of the wait), so a connected but disarmed
  vehicle never makes a file at boot; measured with a grace of 3 s (the default is 30 s, for
  autopilots that boot slowly: the first row on disk then comes 30 s later, none is lost), with
  ``connect_grace = 0``, and with no MAVLink source configured at all;
* the service **with an autopilot**: the simulator (its own process, already running and
  armed, as a powered flight controller is) on a pty at 115200 baud;
* ``companion log --sim`` as shipped (simulator in-process, armed), which also waits 1.1 s for
  its freshly powered emulated chips;
* the reference design (:mod:`benchmarks.reference_design`), which waits 10 s before it logs
  anything, with and without the autopilot;
* a bare **mavutil script** (import pymavlink, open the port, write the first message that
  arrives as a row): the floor of any logger on pymavlink, the baseline of the service with an
  autopilot;
* ``companion version`` (the interpreter and the CLI's imports alone), ``companion --help``
  and ``python -c pass``, for scale.

Except for ``companion log --sim``, the service and the reference design run without the
simulation-only 1.1 s power-up wait: real chips have been powered since boot.

    .venv/bin/python benchmarks/startup.py
    .venv/bin/python benchmarks/startup.py --quick
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a file: make the `benchmarks` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common

POLL = 0.005
TIMEOUT = 30.0
REFERENCE_DELAY = 10.0


def _service(port: str, **env: str) -> tuple[Callable[[Path, str], list[str]], str, dict[str, str]]:
    def command(log_dir: Path, connection: str) -> list[str]:
        return common.service_command(autopilot=connection or "none", log_dir=log_dir,
                                      duration=TIMEOUT, power_up=False)
    return command, port, env


def _sim_in_process(log_dir: Path, connection: str) -> list[str]:
    return [common.COMPANION, "log", "--sim", "--sim-schedule", "armed", "--log-dir",
            str(log_dir), "--duration", f"{TIMEOUT:g}"]


def _reference(delay: float) -> Callable[[Path, str], list[str]]:
    def command(log_dir: Path, connection: str) -> list[str]:
        base = [common.PYTHON, "-m", "benchmarks.reference_design", "--log-dir", str(log_dir),
                "--duration", f"{TIMEOUT:g}", "--start-delay", f"{delay:g}",
                "--no-power-up-wait"]
        return base + (["--connection", connection] if connection else [])
    return command


MAVUTIL_SCRIPT = """
import sys, time
from benchmarks.reference_design import PtyConnection
conn = PtyConnection(sys.argv[1], 115200)
while (msg := conn.recv_match(blocking=True, timeout=1.0)) is None:
    pass
with open(sys.argv[2], "w") as out:
    out.write("time (s);message\\n%.3f;%s\\n" % (time.monotonic(), msg.get_type()))
"""
"""The floor of a logger on pymavlink: import mavutil, open the port, write the first message
that arrives as a row."""


def _mavutil_script(log_dir: Path, connection: str) -> list[str]:
    return [common.PYTHON, "-c", MAVUTIL_SCRIPT, connection, str(log_dir / "first.csv")]


# name -> (command(log_dir, connection), port kind: sim | silent | none, extra environment)
SCENARIOS: dict[str, tuple[Callable[[Path, str], list[str]], str, dict[str, str]]] = {
    "service_no_autopilot": _service("silent", COMPANION_LOG__CONNECT_GRACE="3"),
    "service_no_autopilot_grace_0": _service("silent", COMPANION_LOG__CONNECT_GRACE="0"),
    "service_no_link": _service("none"),
    "service_with_autopilot": _service("sim"),
    "companion_log_sim": (_sim_in_process, "none", {}),
    "reference_no_autopilot": (_reference(REFERENCE_DELAY), "silent", {}),
    "reference_with_autopilot": (_reference(REFERENCE_DELAY), "sim", {}),
    "mavutil_script_with_autopilot": (_mavutil_script, "sim", {}),
}
QUICK = ("service_no_link", "reference_no_autopilot")
BASELINES = {
    "service_no_autopilot": "reference_no_autopilot",
    "service_no_autopilot_grace_0": "reference_no_autopilot",
    "service_no_link": "reference_no_autopilot",
    "service_with_autopilot": "mavutil_script_with_autopilot",
    "companion_log_sim": "reference_with_autopilot",
}


def first_row(name: str, quick: bool) -> float:
    """Seconds from starting scenario ``name`` to its first complete row."""
    factory, port, env = SCENARIOS[name]
    if quick and name.startswith("reference"):
        factory = _reference(0.2)
    with common.temporary_directory("companion-bench-start-") as log_dir:
        sim = common.SimProcess() if port == "sim" else None
        silent = common.SilentPort() if port == "silent" else None
        connection = ""
        if sim is not None:
            connection = sim.__enter__().connection
            time.sleep(0.5)  # the flight controller is up and armed before we start
        if silent is not None:
            connection = silent.__enter__().connection
        try:
            command = factory(log_dir, connection)
            t0 = time.monotonic()
            proc = subprocess.Popen(command, stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL, env=common.child_env(**env),
                                    cwd=common.ROOT)
            try:
                while not common.has_first_row(log_dir):
                    if proc.poll() is not None:
                        raise RuntimeError(f"{name}: exited with {proc.returncode} before a row")
                    if time.monotonic() - t0 > TIMEOUT:
                        raise RuntimeError(f"{name}: no row within {TIMEOUT:g} s")
                    time.sleep(POLL)
                return time.monotonic() - t0
            finally:
                common.stop_process(proc)
        finally:
            if sim is not None:
                sim.__exit__()
            if silent is not None:
                silent.__exit__()


def cli_floor(*args: str) -> float:
    """Seconds for ``companion version`` (the interpreter and the CLI's imports), or for
    ``companion ARGS``."""
    t0 = time.monotonic()
    subprocess.run([common.COMPANION, *(args or ("version",))], check=True,
                   stdout=subprocess.DEVNULL, env=common.child_env())
    return time.monotonic() - t0


def python_floor() -> float:
    """Seconds for the interpreter alone (``python -c pass``), for scale."""
    t0 = time.monotonic()
    subprocess.run([common.PYTHON, "-c", "pass"], check=True, env=common.child_env())
    return time.monotonic() - t0


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.arguments("Start-up to the first row", argv)
    common.compile_sources()  # every process starts as an installed one: bytecode compiled
    repeat = args.repeat or (1 if args.quick else 5)
    names = QUICK if args.quick else tuple(SCENARIOS)
    runs: dict[str, list[float]] = {n: [] for n in names}
    floor: list[float] = []
    helps: list[float] = []
    interpreter: list[float] = []
    for _ in range(repeat):
        floor.append(cli_floor())
        helps.append(cli_floor("--help"))
        interpreter.append(python_floor())
        for name in names:
            runs[name].append(first_row(name, args.quick))
    medians = {n: common.median(v) for n, v in runs.items()}
    table = []
    for name in names:
        base = BASELINES.get(name)
        baseline = medians.get(base) if base else None
        table.append([name, medians[name], "-" if baseline is None else f"{baseline:.3g} ({base})",
                      common.fmt(common.ratio(medians[name], baseline)) if baseline else "-"])
    table.append(["companion version (CLI imports only)", common.median(floor), "-", "-"])
    table.append(["companion --help", common.median(helps), "-", "-"])
    table.append(["python -c pass (the interpreter)", common.median(interpreter), "-", "-"])
    common.print_table(f"Start-up to the first row on disk, seconds, median of {repeat}",
                       ["scenario", "first row (s)", "baseline (s)", "ratio"], table)
    data = {"repeat": repeat, "results": {n: common.summary(v) for n, v in runs.items()},
            "cli_floor_s": common.summary(floor), "cli_help_s": common.summary(helps),
            "python_floor_s": common.summary(interpreter), "baselines": BASELINES,
            "ratios": {n: common.ratio(medians[n], medians[b]) for n, b in BASELINES.items()
                       if n in medians and b in medians}}
    common.write_results("startup", args, data)
    return data


if __name__ == "__main__":
    main()
