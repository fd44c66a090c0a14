"""The SITL tests' wiring of the shared parts: :func:`run_sitl` starts ``python -m sitl`` with
:func:`quad_offboard.service.sitl_process.start_sitl` (a GCS link by default, a log to read, terminated
if the test process dies), and :class:`Client` is :class:`sitl.client.Client` whose failed waits append
every running SITL's log tail."""

from __future__ import annotations

from quad_offboard.service.sitl_process import SitlProcess, diagnostics, parent_death_signal, start_sitl
from sitl.client import Client as _Client
from sitl.client import armed, custom_main, param_int

__all__ = ["Client", "SitlProcess", "armed", "custom_main", "param_int", "parent_death_signal", "run_sitl"]


def run_sitl(*args: str, gcs: bool = True, ready_timeout: float = 120.0) -> SitlProcess:
    """``python -m sitl ARGS`` on free loopback ports; use it as a context manager."""
    return start_sitl(extra=args, gcs=gcs, ready_timeout=ready_timeout, die_with_parent=True)


class Client(_Client):
    on_timeout = staticmethod(diagnostics)
