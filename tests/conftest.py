"""Shared configuration of the test suite.

The suite is grouped by area: ``control/`` (design and controllers), ``sim/``, ``sitl/``, ``link/``
(link layer and the fly service's parts), ``api/`` (the Python API, its target generator and examples)
and ``e2e/`` (whole ``fly`` flights against the SITL); project-wide checks (imports, packaging, the
configuration resolver) sit in ``tests/`` itself.
This file sits in ``tests/`` without an ``__init__.py``, so pytest puts ``tests/`` on ``sys.path``
and the helper modules here (``_sitl_harness``, ``_virtual_time``) import from every area.
"""

from __future__ import annotations

import pytest

from quad_offboard.vehicle.params import VehicleParams, load_vehicle


@pytest.fixture(scope="session")
def params() -> VehicleParams:
    """The paper's vehicle (config/vehicles/paper.yaml, §4.1): the estimated parameters most tests design for."""
    return load_vehicle("paper")
