"""Is a state message one a flying vehicle can send? Limits: positions within 1000 km, speeds 1 km/s,
angles and rates 100 rad(/s), a quaternion of norm 0.5-2, every value finite. A message that fails (a
corrupted frame with a valid CRC, a forged or buggy sender) is dropped by the telemetry intake
(:meth:`quad_offboard.link.telemetry.TelemetryState.handle`) and counted under :func:`absurd_reason`."""

from __future__ import annotations

import math
from typing import Any


def in_range(mtype: str, msg: Any) -> bool:
    """True when every value of the state message is within its limit: one chain of ``-b <= v <= b``
    comparisons (false for NaN and infinities; the quaternion's norm is the same sum as in
    :func:`absurd_reason`), the per-tick path. False says only "look closer" (:func:`absurd_reason`)."""
    if mtype == "ODOMETRY" and len(msg.q) == 4:
        q0, q1, q2, q3 = msg.q
        norm = math.sqrt(sum((q0 * q0, q1 * q1, q2 * q2, q3 * q3)))
        if 0.5 <= norm <= 2.0 and -1e6 <= msg.x <= 1e6 and -1e6 <= msg.y <= 1e6 and -1e6 <= msg.z <= 1e6 \
                and -1e3 <= msg.vx <= 1e3 and -1e3 <= msg.vy <= 1e3 and -1e3 <= msg.vz <= 1e3 \
                and -2.0 <= q0 <= 2.0 and -2.0 <= q1 <= 2.0 and -2.0 <= q2 <= 2.0 and -2.0 <= q3 <= 2.0 \
                and -100.0 <= msg.rollspeed <= 100.0 and -100.0 <= msg.pitchspeed <= 100.0 \
                and -100.0 <= msg.yawspeed <= 100.0:
            return True
    elif mtype == "ATTITUDE":
        if -100.0 <= msg.roll <= 100.0 and -100.0 <= msg.pitch <= 100.0 and -100.0 <= msg.yaw <= 100.0 \
                and -100.0 <= msg.rollspeed <= 100.0 and -100.0 <= msg.pitchspeed <= 100.0 \
                and -100.0 <= msg.yawspeed <= 100.0:
            return True
    elif mtype == "LOCAL_POSITION_NED":
        if -1e6 <= msg.x <= 1e6 and -1e6 <= msg.y <= 1e6 and -1e6 <= msg.z <= 1e6 \
                and -1e3 <= msg.vx <= 1e3 and -1e3 <= msg.vy <= 1e3 and -1e3 <= msg.vz <= 1e3:
            return True
    return False


def absurd_reason(mtype: str, msg: Any) -> str | None:
    """Why the state message is refused (the ``rejected`` key: "<TYPE> non-finite value", "<TYPE> absurd
    value", "<TYPE> bad quaternion"), value by value; None if it is not."""
    if mtype in ("LOCAL_POSITION_NED", "ODOMETRY"):
        values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        bounds = (1e6, 1e6, 1e6, 1e3, 1e3, 1e3)
    else:
        values, bounds = (), ()
    if mtype == "ATTITUDE":
        values = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        bounds = (100.0,) * 6
    elif mtype in ("ATTITUDE_QUATERNION", "ODOMETRY"):
        q = (msg.q1, msg.q2, msg.q3, msg.q4) if mtype == "ATTITUDE_QUATERNION" else tuple(msg.q)
        values = values + (*q, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        bounds = bounds + (2.0,) * 4 + (100.0,) * 3
        norm = math.sqrt(sum(v * v for v in q)) if all(math.isfinite(v) for v in q) else math.nan
        if not 0.5 <= norm <= 2.0:
            return f"{mtype} bad quaternion"
    for v, b in zip(values, bounds):
        if not (math.isfinite(v) and abs(v) <= b):
            return f"{mtype} {'non-finite' if not math.isfinite(v) else 'absurd'} value"
    return None

