"""Wind for the SITL truth model: a constant mean wind plus Dryden turbulence (MIL-F-8785C).

The model lives in :mod:`quad_offboard.vehicle.environment` (one copy), so that a scenario's
``truth.wind`` flies the same gusts in-process (:func:`quad_offboard.sim.closed_loop.simulate`) as here;
this module keeps the SITL's import path.
"""

from __future__ import annotations

from quad_offboard.vehicle.environment import (
    DrydenWind,
    WindConfig,
    discretise_shaping_filter,
    dryden_transfer_functions,
    psd_sqrt,
)

__all__ = ["DrydenWind", "WindConfig", "discretise_shaping_filter", "dryden_transfer_functions", "psd_sqrt"]
