"""Is the SITL flying the scenario this flight is about?

``quad-sitl --scenario S`` sets the truth side of a flight (true mass and inertia, wind, events, start
point) and ``fly --scenario S`` the reference side; with two different files the flight runs and reports
the figures of a run that never happened. The SITL publishes the fingerprint of its scenario
(:func:`quad_offboard.scenario.scenario_fingerprint`) as the read-only parameter ``SITL_SCEN_ID``; ``fly``
reads it before engaging. A real autopilot has no such parameter (no answer: nothing to check), nor has a
SITL started without a scenario (0: it flies whatever it is asked, as a vehicle would).
"""

from __future__ import annotations

import logging

from quad_offboard.config import ConfigError, config_names
from quad_offboard.scenario import Scenario, load_scenario, scenario_fingerprint

log = logging.getLogger(__name__)

PARAM = "SITL_SCEN_ID"


def bundled_scenario_with(fingerprint: int) -> str | None:
    """The name of the bundled scenario with this fingerprint, if one has it."""
    for name in config_names("scenarios"):
        try:
            if scenario_fingerprint(load_scenario(name)) == fingerprint:
                return name
        except ConfigError:
            continue
    return None


def mismatch_message(theirs: int, scenario: Scenario) -> str | None:
    """None if the SITL's fingerprint *theirs* is this flight's (or 0: no scenario), else what to do."""
    ours = scenario_fingerprint(scenario)
    if theirs in (0, ours):
        return None
    other = bundled_scenario_with(theirs)
    what = f"scenario '{other}'" if other else f"a scenario that is not this one (fingerprint {theirs:06x})"
    fix = f"`quad-sitl --scenario {scenario.name}`" if other else "the same scenario file"
    return (f"the SITL runs {what}, this flight is scenario '{scenario.name}' (fingerprint {ours:06x}): the "
            f"figures would be of a flight that never happened. Start the SITL with {fix}, or fly "
            f"{'--scenario ' + other if other else 'the SITL' + chr(39) + 's scenario'}")


async def check_sitl_scenario(session, scenario: Scenario, timeout: float = 0.3) -> str | None:
    """Read ``SITL_SCEN_ID`` from the autopilot; the mismatch message, or None (same scenario, no
    scenario, or not a SITL of ours)."""
    theirs = await session.read_param(PARAM, timeout=timeout)
    if theirs is None:
        log.debug("no %s parameter: not the bundled SITL, no scenario to compare", PARAM)
        return None
    msg = mismatch_message(int(theirs), scenario)
    if msg is None and int(theirs) != 0:
        log.info("the SITL runs this flight's scenario (fingerprint %06x)", int(theirs))
    return msg
