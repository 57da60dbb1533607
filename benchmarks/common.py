"""Shared helpers of the benchmarks: process accounting from /proc, statistics, the simulator
as its own process, result tables and JSON files.

Every figure is a median of several repetitions and is reported next to a baseline measured in
the same run, with their ratio: the machines these run on are shared and drift by up to ~1.5x,
so lone absolute times mean little.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import platform
import re
import select
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
PYTHON = sys.executable
COMPANION = str(Path(sys.executable).with_name("companion"))
CLK_TCK = os.sysconf("SC_CLK_TCK")
RESULT_SCHEMA = 1
PACKAGES = ("companion-core", "pymavlink", "fastcrc", "pydantic", "typer",
            "rich", "pluggy", "smbus2", "lxml", "numpy")


# --- command line -------------------------------------------------------------------------------


def arguments(description: str, argv: Sequence[str] | None = None,
              extra: Any = None) -> argparse.Namespace:
    """The options every benchmark takes: ``--quick``, ``--repeat N``, ``--results-dir``.

    ``extra`` is called with the parser to add a benchmark's own options.
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--quick", action="store_true",
                        help="a short smoke run (seconds): checks the script, not the figures")
    parser.add_argument("--repeat", type=int, default=None,
                        help="repetitions of each measurement (median reported)")
    parser.add_argument("--results-dir", type=Path, default=RESULTS,
                        help=f"where the JSON result goes (default {RESULTS})")
    if extra is not None:
        extra(parser)
    args = parser.parse_args(argv)
    if args.repeat is not None and args.repeat < 1:
        parser.error("--repeat must be at least 1")
    return args


# --- the machine --------------------------------------------------------------------------------


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (or the platform's name for it)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def package_versions() -> dict[str, str | None]:
    """Installed version of each package that matters for the figures (None: not installed)."""
    versions: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    load = os.getloadavg()
    return {
        "nproc": os.cpu_count(),
        "cpu_model": cpu_model(),
        "kernel": platform.release(),
        "python": platform.python_version(),
        "packages": package_versions(),
        "load_average_1min": round(load[0], 2),
    }


# --- /proc accounting ---------------------------------------------------------------------------


def cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far, all its threads included
    (``utime`` + ``stime`` of /proc/<pid>/stat, in clock ticks of 1/SC_CLK_TCK s)."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2:].split()
    # fields[0] is field 3 of proc(5) (state); utime and stime are fields 14 and 15
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def memory_kib(pid: int) -> dict[str, int]:
    """``VmRSS`` (resident now) and ``VmHWM`` (peak resident) of ``pid``, in KiB."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


def thread_switches(pid: int) -> dict[str, tuple[str, int]]:
    """Thread id -> (kernel name, voluntary context switches so far: its wake-ups), from
    ``/proc/<pid>/task/*/status``."""
    found = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            status = (task / "status").read_text()
        except OSError:  # the thread ended meanwhile
            continue
        for line in status.splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                found[task.name] = (name, int(line.split()[1]))
    return found


def thread_cpu_ns(pid: int) -> dict[str, tuple[str, int]]:
    """Thread id -> (kernel name, nanoseconds on a CPU so far), from
    ``/proc/<pid>/task/*/schedstat``: far finer than the 10 ms clock ticks of utime + stime,
    which at 0.6 % of a core are 12 ticks in a 20 s window."""
    found = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            found[task.name] = (name, int((task / "schedstat").read_text().split()[0]))
        except OSError:  # the thread ended meanwhile
            continue
    return found


def thread_key(name: str) -> str:
    """The name a thread's figures are kept under: the MAVLink thread's kernel name holds its
    port, so every MAVLink thread counts as ``mavlink``."""
    return "mavlink" if name.startswith("mavlink") else name


@dataclasses.dataclass
class CpuSample:
    """CPU used by a process over a window of wall-clock time."""

    cpu_s: float
    wall_s: float
    rss_kib: int = 0
    peak_rss_kib: int = 0

    @property
    def cores(self) -> float:
        """CPU-seconds per wall-second: 0.02 is 2 % of one core."""
        return self.cpu_s / self.wall_s if self.wall_s > 0 else 0.0


def measure_cpu(pid: int, warmup: float, window: float,
                alive: Any = None) -> CpuSample:
    """Wait ``warmup`` s, then measure ``pid``'s CPU over ``window`` s of wall-clock time.

    ``alive`` (a Popen) makes a process that exits early an error instead of a silent zero.
    """
    time.sleep(warmup)
    if alive is not None and alive.poll() is not None:
        raise RuntimeError(f"process {pid} exited with {alive.returncode} before measuring")
    c0, t0 = cpu_seconds(pid), time.monotonic()
    time.sleep(window)
    c1, t1 = cpu_seconds(pid), time.monotonic()
    mem = memory_kib(pid)
    return CpuSample(c1 - c0, t1 - t0, mem.get("VmRSS", 0), mem.get("VmHWM", 0))


# --- statistics ---------------------------------------------------------------------------------


def median(values: Sequence[float]) -> float:
    """The median (NaN of nothing)."""
    return statistics.median(values) if values else float("nan")


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile (0..100), nearest-rank on the sorted values."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    rank = max(1, round(q / 100.0 * len(ordered) + 0.5 - 1e-9))
    return ordered[min(rank, len(ordered)) - 1]


def ratio(value: float, baseline: float) -> float | None:
    """``value / baseline``, or None when the baseline is zero."""
    if baseline == 0 or baseline != baseline:
        return None
    return value / baseline


def summary(values: Sequence[float]) -> dict[str, Any]:
    """Median, minimum, maximum and the raw values of one measurement's repetitions."""
    return {"median": median(values), "min": min(values) if values else None,
            "max": max(values) if values else None, "runs": list(values)}


# --- output -------------------------------------------------------------------------------------


def fmt(value: Any, digits: int = 3) -> str:
    """A number with ``digits`` significant digits, or ``-``."""
    if value is None or (isinstance(value, float) and value != value):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 10 ** digits else f"{value:,.0f}"
    return str(value)


def print_table(title: str, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
    """A plain Markdown table on stdout (pasteable into docs/performance.md)."""
    cells = [[fmt(c) if not isinstance(c, str) else c for c in row] for row in rows]
    widths = [max(len(str(h)), *(len(r[i]) for r in cells)) for i, h in enumerate(header)]
    print(f"\n{title}\n")
    print("| " + " | ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for row in cells:
        print("| " + " | ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)) + " |")
    sys.stdout.flush()


def write_results(name: str, args: argparse.Namespace, data: dict[str, Any]) -> Path:
    """Write ``<results-dir>/<name>.json`` (``<name>-quick.json`` for a quick run)."""
    directory: Path = args.results_dir
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}{'-quick' if args.quick else ''}.json"
    document = {
        "schema": RESULT_SCHEMA,
        "benchmark": name,
        "quick": bool(args.quick),
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "machine": machine(),
        **data,
    }
    path.write_text(json.dumps(document, indent=2, default=_json_default) + "\n")
    print(f"\nresults: {path}")
    return path


def _json_default(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return dataclasses.asdict(value)
    raise TypeError(f"cannot store {type(value).__name__} in the results")


# --- processes ----------------------------------------------------------------------------------


def compile_sources() -> None:
    """Byte-compile Companion's own modules (the core, the plugins, these benchmarks) as pip
    does when it installs them, so that every measured process starts as an installed service
    does: from a checkout run with ``PYTHONDONTWRITEBYTECODE`` set, each start would compile
    every module it imports, and the peak RSS of `companion log` would count the compiler's
    memory (1.4 MiB here) and its start-up the compiler's time."""
    import compileall

    for directory in (ROOT / "companion_core", ROOT / "plugins", ROOT / "benchmarks"):
        if not compileall.compile_dir(directory, quiet=1):
            raise RuntimeError(f"{directory}: a module does not compile")


def child_env(**extra: str) -> dict[str, str]:
    """The environment for benchmark children: unbuffered output, the repository importable."""
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    env.update(extra)
    return env


def stop_process(proc: subprocess.Popen[Any], timeout: float = 5.0) -> int | None:
    """SIGTERM (a clean stop), then SIGKILL after ``timeout`` s; returns the exit status."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


_CONNECT = re.compile(r'connection = "([^"]+)"')


class SimProcess:
    """``companion sim-vehicle --pty`` as its own process, so its CPU is not the service's.

    ``connection`` is the pty to open once started. ``armed`` holds the vehicle armed (rows are
    written the whole time), else it stays disarmed.
    """

    def __init__(self, *, baud: int = 115200, armed: bool = True, frame: str = "rover") -> None:
        self.baud = baud
        self.command = [COMPANION, "sim-vehicle", "--pty", "--quiet", "--baud", str(baud),
                        "--frame", frame, "--sim-schedule", "armed" if armed else "disarmed"]
        self.proc: subprocess.Popen[str] | None = None
        self.connection = ""

    def __enter__(self) -> SimProcess:
        self.proc = subprocess.Popen(self.command, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, env=child_env())
        found = threading.Event()
        lines: list[str] = []

        def read() -> None:
            # keeps reading to the end, so the simulator never blocks on a full pipe
            assert self.proc is not None and self.proc.stdout is not None
            for line in self.proc.stdout:
                lines.append(line)
                match = _CONNECT.search(line)
                if match and not found.is_set():
                    self.connection = match.group(1)
                    found.set()
            found.set()

        threading.Thread(target=read, daemon=True).start()
        # a bound for a simulator that never starts, not a speed: the benchmark test starts six
        # scripts at once, and on a loaded machine their imports alone can take tens of seconds
        if found.wait(90.0) and self.connection:
            return self
        stop_process(self.proc)
        raise RuntimeError("companion sim-vehicle did not print its connection: "
                           + "".join(lines)[-500:])

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None:
            stop_process(self.proc)
            if self.proc.stdout is not None:
                self.proc.stdout.close()


class SilentPort:
    """A pseudo-terminal nobody speaks on: an autopilot port with the autopilot off.

    What the service writes to it (its heartbeat) is read and discarded here, so the pty never
    fills up; ``connection`` is the device to give the service.
    """

    def __init__(self) -> None:
        import tty

        self.master, self._slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self._slave)
        self.connection = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drain, daemon=True)

    def _drain(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.master], [], [], 0.2)
            if ready:
                with contextlib.suppress(OSError):
                    os.read(self.master, 65536)

    def __enter__(self) -> SilentPort:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(1.0)
        for fd in (self.master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


TMPFS = Path("/dev/shm")
"""Where the service's status file goes in the benchmarks: tmpfs, as /run is on a Raspberry Pi
(this machine's /run and /tmp are ext4, where replacing a file by rename costs a data flush)."""


def runtime_directory(tmpfs: bool = True) -> tempfile.TemporaryDirectory[str]:
    """A scratch ``RUNTIME_DIRECTORY`` for the service: on :data:`TMPFS` (when the machine has
    it), or in the default temporary directory with ``tmpfs=False``."""
    where = TMPFS if tmpfs and TMPFS.is_dir() else None
    return tempfile.TemporaryDirectory(prefix="companion-bench-run-", dir=where)


@contextlib.contextmanager
def temporary_directory(prefix: str) -> Iterator[Path]:
    """A scratch directory (for logs), removed afterwards even when files are read-only."""
    with tempfile.TemporaryDirectory(prefix=prefix) as name:
        yield Path(name)
        for path in Path(name).rglob("*"):
            with contextlib.suppress(OSError):
                path.chmod(0o644)


def service_command(*, autopilot: str, log_dir: Path, duration: float, sensors: int = 6,
                    power_up: bool = True, extra: Sequence[str] = (),
                    patches: Sequence[str] = ()) -> list[str]:
    """The command line of ``companion log`` with emulated sensors and ``autopilot`` (a
    connection string, or ``none`` for no MAVLink source at all), through
    :mod:`benchmarks.service`."""
    command = [PYTHON, "-m", "benchmarks.service", "--autopilot", autopilot,
               "--sensors", str(sensors)]
    if not power_up:
        command.append("--no-power-up-wait")
    for patch in patches:
        command += ["--patch", patch]
    return [*command, "--", "--log-dir", str(log_dir), "--duration", f"{duration:g}", *extra]


def has_first_row(directory: Path) -> bool:
    """True once a CSV in ``directory`` holds its header and at least one complete row."""
    for path in directory.glob("*.csv"):
        with contextlib.suppress(OSError):
            if path.read_bytes().count(b"\n") >= 2:
                return True
    return False
