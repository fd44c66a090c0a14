"""The offboard service behind ``quad-offboard fly`` and ``quad-offboard demo``.

Telemetry in (``quad_offboard.link``), the controller stepped at a fixed rate (the same object the
in-process simulation uses), setpoints out (:mod:`.outputs`), the PX4/ArduPilot handshake
(:mod:`.handshake`), a safety supervisor (:mod:`.supervisor`) and the flight runner (:mod:`.runner`).
"""
