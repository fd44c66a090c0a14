"""The compiled controller step: the whole of eq. 24-46 for one period in one call, on flat arrays.

:class:`~quad_offboard.control.mrac.MRACController` is the readable specification of the adaptive law
(one object per filter, one line per equation). It costs about a millisecond per period, nearly all of
it in hundreds of tiny numpy calls; the arithmetic is a few thousand flops. This module runs the very
same law as one compiled function, :func:`mrac_step`, whose every number comes from the specification
object it is built from:

* the discrete filters of the specification (their ``Phi``, ``G0``, ``G1``, ``C``, ``D``: F[omega] and
  F[u] of eq. 35/39, xi_m F[e] of eq. 35, the reference models xi_m^{-1} of eq. 24) are copied, not
  re-derived, so a change of filter, pole, hold or discretisation in the specification flows here;
* the LDS factors, Theta_0, Psi_0, lambda_0, the mask, Gamma_theta and the projection bounds are those
  the specification computed;
* the step itself (eq. 24, 28, 35-44, the exact integral of the frozen-regressor gradient flow and the
  robust modifications) is written out with explicit loops over preallocated arrays: one compiled call
  per period, no allocation, no BLAS on 4x4 matrices.

It is checked equal to the specification at every tick (``tests/control/test_fast_controller.py``: every preset,
both plants, every bundled scenario, 1e-9 relative on u). A change of the adaptive law is made in
:mod:`quad_offboard.control.mrac` first and then here; that test fails until both agree.

Layout. Everything a step needs lives in three flat arrays, so that numba's dispatch (whose cost grows
with the number of arguments) is paid for six arguments, and so that a batch runner can keep thousands
of controllers in one 2-D array and call :func:`mrac_step` from compiled code:

* ``cf`` (float64, constant): matrices and scalars, at offsets listed in ``ci``;
* ``ci`` (int64, constant): dimensions, flags and the offsets (indices ``I_*`` below);
* ``st`` (float64, mutable): Theta, Psi, lambda, the filter states, the previous inputs, flags and the
  scratch space of the step.

The outputs are written to ``out``: u (m), y (m), y_m (m), e (m), r (m) and the six diagnostics of
:data:`DIAGNOSTIC_NAMES`.

Where the parts are: the indices and the packing of a specification into the arrays in
:mod:`~quad_offboard.control.fast_layout`; the step (eq. 24, 28, 35-40, drift compensation, observer)
in :mod:`~quad_offboard.control.fast_step`; the adaptive laws and robust modifications (eq. 41-44) in
:mod:`~quad_offboard.control.fast_adapt`; the small kernels in :mod:`~quad_offboard.control.fast_linalg`;
here, the controller object around them.
"""

from __future__ import annotations

import numpy as np

from quad_offboard.control.base import ControlOutput
from quad_offboard.control.fast_layout import (
    DIAGNOSTIC_NAMES,
    F_HIT,
    F_LATCHED,
    I_KD,
    I_NOM,
    N_DIAG,
    S_FLAGS,
    S_LAM,
    S_PSI,
    S_THETA,
    pack_controller,
    reset_state,
)
from quad_offboard.control.fast_linalg import integral_of_decay
from quad_offboard.control.fast_step import mrac_step
from quad_offboard.control.mrac import MRACController
from quad_offboard.jit import JIT_AVAILABLE
from quad_offboard.trajectories.base import ReferenceSample

__all__ = ["DIAGNOSTIC_NAMES", "N_DIAG", "FastMRACController", "integral_of_decay", "mrac_step",
           "pack_controller", "reset_state"]


class FastMRACController:
    """The compiled twin of an :class:`MRACController` (same Controller protocol, same outputs).

    Built from the specification object *spec*; attributes it does not define itself (``design``,
    ``factors``, ``config``, ``plant``, ...) are the specification's. ``theta``, ``psi`` and
    ``lambdas`` are views of the live compiled state.
    """

    compiled = JIT_AVAILABLE

    def __init__(self, spec: MRACController) -> None:
        self.spec = spec
        self.name = spec.name
        self.period_s = spec.period_s
        self.plant = spec.plant
        self.cf, self.ci, size = pack_controller(spec)
        self.st = np.zeros(size)
        self._m = spec.m
        self._adapt = bool(spec.config.adapt)
        self._kd = int(self.ci[I_KD])
        self.reset(0.0, spec.plant.x_hat.copy())
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) now, on a scratch copy of the state, so that the first
        period of a flight does not pay for it."""
        x = np.ascontiguousarray(self.spec.plant.x_hat, dtype=float)
        derivs = np.zeros((self._m, max(self._kd, 5)))
        out = np.empty(5 * self._m + N_DIAG)
        mrac_step(self.cf, self.ci, self.st.copy(), x, derivs, out)

    def __getattr__(self, name: str):
        # only called for attributes not found on self: the specification's design data
        return getattr(self.__dict__["spec"], name)

    @property
    def theta(self) -> np.ndarray:
        nom, m = int(self.ci[I_NOM]), self._m
        return self.st[self.ci[S_THETA] : self.ci[S_THETA] + nom * m].reshape(nom, m)

    @property
    def psi(self) -> np.ndarray:
        m = self._m
        return self.st[self.ci[S_PSI] : self.ci[S_PSI] + m * m].reshape(m, m)

    @property
    def lambdas(self) -> list[np.ndarray]:
        m = self._m
        lam = self.st[self.ci[S_LAM] : self.ci[S_LAM] + m * m].reshape(m, m)
        return [lam[i, :i].copy() for i in range(m)]

    @property
    def _hit_bound(self) -> bool:
        return bool(self.st[self.ci[S_FLAGS] + F_HIT])

    @property
    def _alarm_latched(self) -> bool:
        return bool(self.st[self.ci[S_FLAGS] + F_LATCHED])

    def reset(self, t: float, x: np.ndarray) -> None:
        """As :meth:`MRACController.reset`."""
        reset_state(self.spec, self.cf, self.ci, self.st, x)
        self.t0 = float(t)

    def step(self, t: float, x: np.ndarray, ref: ReferenceSample) -> ControlOutput:
        """As :meth:`MRACController.step`, in one compiled call."""
        m = self._m
        if not (isinstance(x, np.ndarray) and x.dtype == np.float64 and x.flags.c_contiguous):
            x = np.ascontiguousarray(x, dtype=float)
        d = ref.derivs
        if not (isinstance(d, np.ndarray) and d.dtype == np.float64 and d.flags.c_contiguous
                and d.shape[1] >= self._kd):
            d = np.ascontiguousarray(d, dtype=float)
            if d.shape[1] < self._kd:
                raise ValueError(f"the reference needs derivatives up to order {self._kd - 1}, got "
                                 f"{d.shape[1] - 1}")
        out = np.empty(5 * m + N_DIAG)
        mrac_step(self.cf, self.ci, self.st, x, d, out)
        # the six diagnostics as floats in one call (not one numpy scalar and one float() each)
        v = out[5 * m:].tolist()
        if self._adapt:
            diag = {"theta_dev_norm": v[0], "eps_over_m": v[1], "m2": v[2], "alarm": v[3], "psi_norm": v[4],
                    "lambda_norm": v[5]}
        else:
            diag = {"alarm": v[3], "theta_dev_norm": v[0]}
        return ControlOutput(u=out[0:m], y=out[m : 2 * m], y_m=out[2 * m : 3 * m], e=out[3 * m : 4 * m],
                             r=out[4 * m : 5 * m], diagnostics=diag)
