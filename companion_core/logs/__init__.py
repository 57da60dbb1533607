"""Recorded logs: listing, reading, statistics and gaps, plots and exports.

    from companion_core.logs import list_directory, open_log, summarize
    info = open_log("7", Path("/var/lib/companion/logs"))
    summary = summarize(info)

Only the standard library is used here; :mod:`companion_core.logs.plot` needs matplotlib
(``pip install 'companion-core[plot]'``) and :mod:`companion_core.logs.export` needs pyarrow
for Parquet (``pip install 'companion-core[parquet]'``), imported only when called. With that
extra installed, ``summarize`` reads a long log through pyarrow
(:mod:`companion_core.logs.arrow_stats`: the same summary, faster).
"""

from companion_core.logs.catalog import describe, find_log, list_directory, open_log
from companion_core.logs.model import (
    ColumnInfo,
    LogError,
    LogInfo,
    LogUsageError,
    MissingExtraError,
    SensorInfo,
)
from companion_core.logs.reader import LogReader, ReadProblems
from companion_core.logs.stats import ColumnSummary, Summary, summarize

__all__ = [
    "ColumnInfo",
    "ColumnSummary",
    "LogError",
    "LogInfo",
    "LogReader",
    "LogUsageError",
    "MissingExtraError",
    "ReadProblems",
    "SensorInfo",
    "Summary",
    "describe",
    "find_log",
    "list_directory",
    "open_log",
    "summarize",
]
