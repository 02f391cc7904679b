"""A run folder as typed pandas DataFrames, and the usual questions asked of it.

``load(run_dir)`` reads the three Parquet logs a run leaves behind (``plant.parquet``,
``plant_rx.parquet``, ``controller.parquet``), its ``config.json`` and, when the
launcher lived to write it, ``run.json``; it checks every column against the schema
documented in ``docs/logs.md`` and returns a :class:`Run`. The helpers below answer
the questions ``hil report`` answers: latency percentiles, deadline misses over time,
dropouts (periods with no new command at the plant, like pyulog's dropout summary),
lost messages and the task metrics of the CAFVI paper's Table III.

All timestamps are ``CLOCK_MONOTONIC`` nanoseconds (shared by every process on one
Linux host, so stamps from the two processes can be subtracted); simulated times are
seconds since reset. A controller that ran on a clock of its own (``hil run --clock``)
logged its stamps on that clock; :func:`load` maps them onto the plant's.

Every name below is imported from here (``from hil import logs; logs.load(...)``); the
modules behind them each answer one kind of question:

- :mod:`hil.logs.schema`: the files and columns, :class:`Run`, :func:`load`, :class:`LogError`;
- :mod:`hil.logs.clocks`: a controller's own clock mapped onto the plant's, as :func:`load` does;
- :mod:`hil.logs.timing`: latency percentiles per stage, deadline misses, dropouts;
- :mod:`hil.logs.accounting`: messages sent, delivered, refused and lost;
- :mod:`hil.logs.bus`: the CAN bus's figures, from the virtual bus's capture or, on a bus the launcher does not run, merged from both ends' logs;
- :mod:`hil.logs.overhead`: what the harness itself adds to a realtime run's latency;
- :mod:`hil.logs.tasks`: the task's own metrics.
"""

from __future__ import annotations

from hil.logs.accounting import LostMessages, lost_messages, message_accounting
from hil.logs.bus import bus_capture, bus_figures
from hil.logs.clocks import CONTROLLER_CLOCK_COLUMNS
from hil.logs.overhead import OVERHEAD_COLUMNS, harness_overhead
from hil.logs.schema import (
    CONFIG_FILE,
    CONTROLLER_COLUMNS,
    CONTROLLER_FILE,
    LOST_STATUSES,
    NOT_RECEIVED_STATUSES,
    PLANT_COLUMNS,
    PLANT_FILE,
    PLANT_RX_COLUMNS,
    PLANT_RX_FILE,
    RUN_FILE,
    STAGES,
    LogError,
    Run,
    load,
)
from hil.logs.tasks import TASK_METRIC_KEYS, task_metrics
from hil.logs.timing import controller_t_s, deadline_misses, dropout_summary, dropouts, latency_percentiles

__all__ = [
    "CONFIG_FILE", "CONTROLLER_CLOCK_COLUMNS", "CONTROLLER_COLUMNS", "CONTROLLER_FILE", "LOST_STATUSES",
    "NOT_RECEIVED_STATUSES", "OVERHEAD_COLUMNS", "PLANT_COLUMNS", "PLANT_FILE", "PLANT_RX_COLUMNS", "PLANT_RX_FILE",
    "RUN_FILE", "STAGES", "TASK_METRIC_KEYS", "LogError", "LostMessages", "Run",
    "bus_capture", "bus_figures", "controller_t_s", "deadline_misses", "dropout_summary", "dropouts",
    "harness_overhead", "latency_percentiles", "load", "lost_messages", "message_accounting", "task_metrics",
]
