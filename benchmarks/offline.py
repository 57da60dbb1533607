"""Benchmark 10: `companion logs show` and `companion logs export --format parquet` on a long log,
against pandas doing the same in the same run (pandas is a baseline only, never a dependency of
Companion: ``requirements-test.txt`` installs it for this benchmark).

The log: one hour at 5 Hz (18,000 rows) with the columns of a real one (every installed
plugin's sensors and the rover profile's MAVLink messages, about 5 % of the cells empty),
written by the real ``CsvSink`` with its sidecar.

* **show**: :func:`companion_core.logs.stats.summarize` (per column count, missing share, min,
  max, mean, distinct texts, and the gaps, stale spans and sensor faults; through pyarrow's
  CSV reader, as it runs whenever the ``parquet`` extra is installed) against
  ``pandas.read_csv`` plus ``count``, ``isna().mean()``, ``min``, ``max``, ``mean`` of every
  column (the same per-column summary, without the gaps); and the same summary by the Python
  pass (``show_python``: without the extra, or for a log that does not read cleanly), for
  scale;
* **export**: :func:`companion_core.logs.export.export_log` to Parquet (through pyarrow's CSV
  reader, as it runs whenever the ``parquet`` extra is installed) against ``pandas.read_csv``
  plus ``DataFrame.to_parquet`` (pyarrow); and the same export through the Python reader
  (``export_python``: the path a log that does not read cleanly takes), for scale.

CPU seconds of this process (``time.process_time``, all threads: pyarrow's CSV reader and
pandas may use several), repetitions interleaved, median of the paired ratios.

    .venv/bin/python benchmarks/offline.py          # about two minutes
    .venv/bin/python benchmarks/offline.py --quick
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a file: make the `benchmarks` package importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common

TARGET_RATIO = 1.0
"""Each at most what pandas needs for the same."""


def write_log(directory: Path, rows: int, rate: float = 5.0) -> Path:
    """A log of ``rows`` rows at ``rate`` Hz written by the CsvSink (sidecar included)."""
    from benchmarks.csv_sink import columns, make_rows
    from companion_core.config import LogSettings
    from companion_core.sinks.base import Row, Session
    from companion_core.sinks.csv import CsvSink

    cols = columns()
    pool = make_rows(cols, 1.0 / rate)
    sink = CsvSink(LogSettings(directory=directory, fsync_interval=60.0, min_free=0))
    sink.prepare()
    start = pool[0]
    session = Session(1, cols, {"rate_hz": rate, "sensors": []}, "benchmark")
    sink.open(session, start)
    for k in range(1, rows):
        template = pool[k % len(pool)]
        sink.write(Row(k / rate, start.utc.__class__.fromtimestamp(
            start.utc.timestamp() + k / rate, start.utc.tzinfo), template.state,
            template.values))
    sink.close("benchmark", {})
    sink.shutdown()
    return next(directory.glob("*.csv"))


def _cpu(function: Callable[[], Any]) -> float:
    start = time.process_time()
    function()
    return time.process_time() - start


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    args = common.arguments("logs show and export against pandas", argv)
    import pandas as pd

    from companion_core.logs.catalog import describe
    from companion_core.logs.export import export_log
    from companion_core.logs.stats import summarize
    from companion_core.sinks.files import list_logs

    repeat = args.repeat or (1 if args.quick else 5)
    rows = 600 if args.quick else 18_000
    with common.temporary_directory("companion-bench-offline-") as scratch:
        path = write_log(scratch / "logs", rows)
        logfile = next(f for f in list_logs(scratch / "logs") if f.path == path)
        out = scratch / "out"
        out.mkdir()

        def show(arrow: bool = True) -> None:
            summary = summarize(describe(logfile), arrow=arrow)
            if summary.rows != rows:
                raise RuntimeError(f"summarize saw {summary.rows} rows, not {rows}")

        def show_python() -> None:
            show(arrow=False)

        def pandas_show() -> None:
            frame = pd.read_csv(path, sep=";")
            numeric = frame.select_dtypes("number")
            for result in (frame.count(), frame.isna().mean(), numeric.min(), numeric.max(),
                           numeric.mean(), frame.select_dtypes(exclude="number").nunique()):
                len(result)

        def export() -> None:
            export_log(describe(logfile), "parquet", out / "companion.parquet", overwrite=True)

        def export_python() -> None:
            from companion_core.logs import export as export_module

            fast = export_module._parquet_arrow_csv

            def not_clean(*args: Any) -> Any:
                raise export_module.NotClean

            export_module._parquet_arrow_csv = not_clean
            try:
                export_log(describe(logfile), "parquet", out / "python.parquet", overwrite=True)
            finally:
                export_module._parquet_arrow_csv = fast

        def pandas_export() -> None:
            pd.read_csv(path, sep=";").to_parquet(out / "pandas.parquet")

        runs: dict[str, list[float]] = {"show": [], "pandas_show": [], "show_python": [],
                                        "export": [], "pandas_export": [], "export_python": []}
        for _ in range(repeat):
            for name, function in (("show", show), ("pandas_show", pandas_show),
                                   ("show_python", show_python),
                                   ("export", export), ("pandas_export", pandas_export),
                                   ("export_python", export_python)):
                runs[name].append(_cpu(function))
        size = path.stat().st_size
    ratios = {
        "show": common.median([a / b for a, b in zip(runs["show"], runs["pandas_show"],
                                                     strict=True)]),
        "show_python": common.median([a / b for a, b in zip(
            runs["show_python"], runs["pandas_show"], strict=True)]),
        "export": common.median([a / b for a, b in zip(runs["export"], runs["pandas_export"],
                                                       strict=True)]),
        "export_python": common.median([a / b for a, b in zip(
            runs["export_python"], runs["pandas_export"], strict=True)]),
    }
    medians = {name: common.median(values) for name, values in runs.items()}
    common.print_table(
        f"A {rows}-row log ({size / 1e6:.1f} MB), CPU seconds, median of {repeat}",
        ["task", "Companion", "pandas", "ratio (paired)", "target"],
        [["logs show", f"{medians['show']:.3f}", f"{medians['pandas_show']:.3f}",
          common.fmt(ratios["show"]), f"<= {TARGET_RATIO:g}"],
         ["the same by the Python pass (no pyarrow)", f"{medians['show_python']:.3f}",
          f"{medians['pandas_show']:.3f}", common.fmt(ratios["show_python"]), "-"],
         ["logs export --format parquet", f"{medians['export']:.3f}",
          f"{medians['pandas_export']:.3f}", common.fmt(ratios["export"]),
          f"<= {TARGET_RATIO:g}"],
         ["the same through the Python reader", f"{medians['export_python']:.3f}",
          f"{medians['pandas_export']:.3f}", common.fmt(ratios["export_python"]), "-"]])
    data = {"repeat": repeat, "rows": rows, "bytes": size, "results": {
        name: common.summary(values) for name, values in runs.items()}, "ratios": ratios,
        "target_ratio": TARGET_RATIO,
        "meets_target": ratios["show"] <= TARGET_RATIO and ratios["export"] <= TARGET_RATIO}
    common.write_results("offline", args, data)
    return data


if __name__ == "__main__":
    main()
