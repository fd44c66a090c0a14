"""Reference generation: trajectories y_d = [z, y, x, psi] with analytic derivatives
up to snap, and the reference input r = xi_m(s)[y_d] of eq. 24.

>>> traj = build_trajectory({"type": "circle", "radius_m": 0.5, "period_s": 4.0})
>>> traj.derivatives(0.0).shape
(4, 5)
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import Any

from quad_offboard.config import ConfigError, build_dataclass
from quad_offboard.trajectories.base import N_DERIVS, Trajectory
from quad_offboard.trajectories.reference import reference_input
from quad_offboard.trajectories.types import (
    REFERENCE_TYPES,
    CircleReference,
    Figure8Reference,
    HoverReference,
    SmoothStepReference,
    StepReference,
    WaypointsReference,
    rest_to_rest_blend,
)

__all__ = [
    "N_DERIVS", "REFERENCE_TYPES", "CircleReference", "Figure8Reference", "HoverReference",
    "SmoothStepReference", "StepReference", "Trajectory", "WaypointsReference", "build_trajectory",
    "parse_reference", "reference_input", "rest_to_rest_blend",
]


def parse_reference(spec: Mapping[str, Any], where: str = "reference"):
    """The reference dataclass of a scenario's ``reference:`` mapping (``type`` selects it).

    Unknown types and unknown keys raise :class:`ConfigError` with a did-you-mean hint.
    """
    if not isinstance(spec, Mapping) or "type" not in spec:
        raise ConfigError(f"{where}: needs a 'type' (one of {', '.join(REFERENCE_TYPES)})")
    kind = spec["type"]
    if kind not in REFERENCE_TYPES:
        hint = difflib.get_close_matches(str(kind), list(REFERENCE_TYPES), n=1)
        msg = f"{where}.type: unknown trajectory {kind!r}; known: {', '.join(REFERENCE_TYPES)}"
        raise ConfigError(msg + (f" (did you mean {hint[0]!r}?)" if hint else ""))
    return build_dataclass(REFERENCE_TYPES[kind], spec, where)


def build_trajectory(spec: Mapping[str, Any], default_heading_deg: float = 0.0,
                     where: str = "reference") -> Trajectory:
    """Build the :class:`Trajectory` of a ``reference:`` mapping; headings not given default to
    *default_heading_deg* (the scenario's ``heading_deg``)."""
    return parse_reference(spec, where).build(default_heading_deg)
