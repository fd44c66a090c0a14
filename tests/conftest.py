"""Shared configuration of the test suite.

The suite is grouped by area: ``control/`` (design and controllers), ``sim/``, ``sitl/``, ``link/``
(link layer and the fly service's parts) and ``e2e/`` (whole ``fly`` flights against the SITL).
This file sits in ``tests/`` without an ``__init__.py``, so pytest puts ``tests/`` on ``sys.path``
and the helper modules here (``_sitl_harness``) import from every area.
"""
