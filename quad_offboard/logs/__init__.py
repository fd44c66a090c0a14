"""Run logs: the per-tick controller log shared by ``simulate --log`` and ``fly``."""

from quad_offboard.logs.controller_log import (
    MAGIC,
    TIMING_FIELDS,
    ControllerLogWriter,
    FlightRecord,
    LogFormatError,
    read_controller_log,
    write_record,
)

__all__ = ["MAGIC", "TIMING_FIELDS", "ControllerLogWriter", "FlightRecord", "LogFormatError",
           "read_controller_log", "write_record"]
