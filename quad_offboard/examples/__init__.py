"""Three short flights on the API (docs/api.md), each runnable as ``python -m quad_offboard.examples.NAME``
against a running ``quad-sitl`` (or a vehicle): ``square``, ``figure8``, ``moving_target``."""
