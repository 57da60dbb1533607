"""Benchmark 9: what `companion web` and the status file cost the logging service.

Two measurements, both with six emulated sensors and the simulated rover over a pty (its own
process), at 5 Hz:

* **the status publisher**: `companion log` as it is (status.json once a second) against the
  same command with publishing off (``INTERVAL_S=0``), fresh processes, interleaved;
* **the page, in the same run**: one `companion log` process measured in consecutive windows:
  without `companion web`; with it running and no browser; with one headless Chromium showing
  the live page (server-sent events once a second); and without it again (the two ends
  bracket any drift of the machine). The web process's own CPU is measured in the same
  windows. Page weight: the bytes of what the live and a flight page load.

    .venv/bin/python benchmarks/web.py            # about 8 minutes
    .venv/bin/python benchmarks/web.py --quick    # under a minute, figures meaningless
"""

from __future__ import annotations

import contextlib
import json
import re
import subprocess
import sys
import time
import urllib.request
from collections.abc import Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a file: make the `benchmarks` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
NO_STATUS = "companion_core.status.publisher:INTERVAL_S=0"
PHASES = ("without_web", "web_idle", "web_one_browser", "without_web_again")


def measure(pids: dict[str, int], window: float) -> dict[str, float]:
    """CPU cores used by each of ``pids`` over the same ``window`` seconds."""
    before = {k: common.cpu_seconds(p) for k, p in pids.items()}
    t0 = time.monotonic()
    time.sleep(window)
    wall = time.monotonic() - t0
    return {k: (common.cpu_seconds(p) - before[k]) / wall for k, p in pids.items()}


def start_web(log_dir: Path, status: Path, output: Path) -> tuple[subprocess.Popen[str], str]:
    handle = output.open("w")
    proc = subprocess.Popen([common.COMPANION, "web", "--port", "0", "--dir", str(log_dir),
                             "--status-file", str(status)], stdout=handle,
                            stderr=subprocess.STDOUT, text=True, env=common.child_env())
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        match = re.search(r"serving (http://\S+/)", output.read_text())
        if match:
            return proc, match[1]
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    common.stop_process(proc)
    raise RuntimeError("companion web did not start: " + output.read_text()[-500:])


def page_weight(url: str) -> dict[str, int]:
    """Bytes the live page and a flight page load (files and first API answers)."""
    def size(path: str) -> int:
        with urllib.request.urlopen(url + path.lstrip("/"), timeout=30) as response:
            return len(response.read())

    live = ["/", "/static/app.css", "/static/common.js", "/static/live.js", "/api/status"]
    weight = {"live_page_bytes": sum(size(p) for p in live), "status_event_bytes": size(
        "/api/status")}
    with urllib.request.urlopen(url + "api/flights", timeout=30) as response:
        flights = json.loads(response.read())["flights"]
    if flights:
        name = flights[-1]["name"]
        flight = ["/flights/" + name, "/static/app.css", "/static/common.js",
                  "/static/flight.js", "/static/vendor/uplot/uPlot.iife.min.js",
                  "/static/vendor/uplot/uPlot.min.css", f"/api/flights/{name}",
                  f"/api/flights/{name}/series"]
        weight["flight_page_bytes"] = sum(size(p) for p in flight)
        weight["flight_rows"] = flights[-1]["rows"] or 0
    return weight


def same_run(warmup: float, window: float, browser_available: bool) -> dict[str, Any]:
    """One logger process through the four phases."""
    phases: dict[str, Any] = {}
    with (common.SimProcess() as sim,
          common.temporary_directory("companion-bench-web-") as log_dir,
          common.runtime_directory() as runtime):
        status = Path(runtime) / "status.json"
        duration = warmup + 4 * window + 60
        service = subprocess.Popen(
            common.service_command(autopilot=sim.connection, log_dir=log_dir,
                                   duration=duration, extra=["--sim-schedule", "armed"]),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env=common.child_env(RUNTIME_DIRECTORY=runtime), cwd=common.ROOT)
        web = None
        try:
            time.sleep(warmup)
            phases["without_web"] = measure({"service": service.pid}, window)
            web, url = start_web(log_dir, status, Path(runtime) / "web.out")
            time.sleep(2.0)  # its start-up is over
            phases["web_idle"] = measure({"service": service.pid, "web": web.pid}, window)
            weight = page_weight(url)
            if browser_available:
                from playwright.sync_api import sync_playwright

                with sync_playwright() as playwright:
                    browser = playwright.chromium.launch(executable_path=CHROMIUM,
                                                         args=CHROMIUM_ARGS)
                    page = browser.new_page(viewport={"width": 390, "height": 844})
                    page.goto(url)
                    page.wait_for_selector("#sensors tr[data-name]", timeout=60000)
                    time.sleep(2.0)
                    phases["web_one_browser"] = measure(
                        {"service": service.pid, "web": web.pid}, window)
                    browser.close()
            common.stop_process(web)
            web = None
            time.sleep(1.0)
            phases["without_web_again"] = measure({"service": service.pid}, window)
        finally:
            if web is not None:
                common.stop_process(web)
            common.stop_process(service)
    return {"phases": phases, "weight": weight}


def publisher_run(warmup: float, window: float, publishing: bool, on: str = "tmpfs") -> float:
    with (common.SimProcess() as sim,
          common.temporary_directory("companion-bench-web-") as log_dir,
          common.runtime_directory(tmpfs=on == "tmpfs") as runtime):
        proc = subprocess.Popen(
            common.service_command(autopilot=sim.connection, log_dir=log_dir,
                                   duration=warmup + window + 5,
                                   patches=() if publishing else (NO_STATUS,)),
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            env=common.child_env(RUNTIME_DIRECTORY=runtime), cwd=common.ROOT)
        try:
            sample = common.measure_cpu(proc.pid, warmup, window, proc)
            written = (Path(runtime) / "status.json").exists()
        finally:
            common.stop_process(proc)
        if written != publishing and window >= 5:  # a quick window may end before the first
            raise RuntimeError(f"status.json {'missing' if publishing else 'written'}")
    return sample.cores


def publish_cost(calls: int) -> dict[str, float]:
    """CPU of one status document, in process: a `--sim` runner logging on its threads, and
    ``calls`` documents built and written from this thread (its own CPU clock), to tmpfs."""
    import threading

    from companion_core.config import load_config
    from companion_core.registry import load_registry
    from companion_core.runner.build import build
    from companion_core.status.publisher import StatusPublisher

    with (common.temporary_directory("companion-bench-web-") as log_dir,
          common.runtime_directory() as runtime):
        settings = load_config(None, {"log.directory": str(log_dir)}, environ={}).settings
        runner, world = build(settings, load_registry(), sim=True, schedule="armed")
        stop = threading.Event()
        thread = threading.Thread(target=runner.run, args=(None, stop), daemon=True)
        thread.start()
        try:
            time.sleep(4.0)  # the vehicle is connected and armed, every sensor read
            publisher = StatusPublisher(runner, Path(runtime) / "status.json", threaded=False)
            publisher.publish()
            c0, w0 = time.thread_time(), time.perf_counter()
            for _ in range(calls):
                publisher.publish()
            cpu, wall = time.thread_time() - c0, time.perf_counter() - w0
            size = (Path(runtime) / "status.json").stat().st_size
            publisher.close()
        finally:
            stop.set()
            thread.join(10.0)
            if world is not None:
                world.close()
    return {"cpu_ms": cpu / calls * 1e3, "wall_ms": wall / calls * 1e3, "bytes": size,
            "cores_at_1hz": cpu / calls}


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.arguments("What companion web and the status file cost the service", argv)
    repeat = args.repeat or (1 if args.quick else 3)
    warmup, window = (2.0, 0.5) if args.quick else (6.0, 15.0)
    browser = Path(CHROMIUM).exists()
    publisher: dict[str, list[float]] = {"status_on": [], "status_off": [],
                                         "status_on_ext4": []}
    runs = []
    for _ in range(repeat):  # interleaved, so a drift of the machine hits every case
        publisher["status_on"].append(publisher_run(warmup, window, True))
        publisher["status_off"].append(publisher_run(warmup, window, False))
        publisher["status_on_ext4"].append(publisher_run(warmup, window, True, "ext4"))
        runs.append(same_run(warmup, window, browser))
    phases: dict[str, Any] = {}
    for phase in PHASES:
        present = [r["phases"][phase] for r in runs if phase in r["phases"]]
        if not present:
            continue
        phases[phase] = {"service_cores": common.summary([p["service"] for p in present]),
                         "web_cores": common.summary([p["web"] for p in present])
                         if "web" in present[0] else None}
    baseline = common.median([(r["phases"]["without_web"]["service"]
                               + r["phases"]["without_web_again"]["service"]) / 2 for r in runs])
    rows = []
    for phase, entry in phases.items():
        med = entry["service_cores"]["median"]
        entry["ratio_to_without_web"] = common.ratio(med, baseline)
        web = entry["web_cores"]
        rows.append([phase, f"{med * 100:.2f} %", common.fmt(entry["ratio_to_without_web"]),
                     "-" if web is None else f"{web['median'] * 100:.2f} %"])
    common.print_table(f"The service's CPU in one run, median of {repeat}, window {window:g} s",
                       ["phase", "service CPU", "ratio to without web", "web process CPU"],
                       rows)
    on, off = common.median(publisher["status_on"]), common.median(publisher["status_off"])
    ext4 = common.median(publisher["status_on_ext4"])
    common.print_table(
        f"The status publisher, fresh processes, median of {repeat}",
        ["case", "service CPU", "ratio"],
        [["publishing status.json to tmpfs (/run on a Pi)", f"{on * 100:.2f} %",
          common.fmt(common.ratio(on, off))],
         ["publishing status.json to ext4 (the /tmp fallback)", f"{ext4 * 100:.2f} %",
          common.fmt(common.ratio(ext4, off))],
         ["publishing off", f"{off * 100:.2f} %", "1"]])
    cost = publish_cost(20 if args.quick else 500)
    print(f"\none status document: {cost['cpu_ms']:.3f} ms of CPU ({cost['wall_ms']:.3f} ms wall),"
          f" {cost['bytes']} bytes: {cost['cores_at_1hz'] * 100:.3f} % of a core at 1 Hz")
    weight = runs[-1]["weight"]
    print("\npage weight: " + ", ".join(f"{k} {v}" for k, v in weight.items()))
    data = {"repeat": repeat, "warmup_s": warmup, "window_s": window,
            "browser": browser, "phases": phases, "baseline_cores": baseline,
            "publisher": {"status_on": common.summary(publisher["status_on"]),
                          "status_off": common.summary(publisher["status_off"]),
                          "status_on_ext4": common.summary(publisher["status_on_ext4"]),
                          "ratio": common.ratio(on, off),
                          "ratio_ext4": common.ratio(ext4, off)},
            "publish_cost": cost, "page_weight": weight, "raw": runs}
    common.write_results("web", args, data)
    return data


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        main()
