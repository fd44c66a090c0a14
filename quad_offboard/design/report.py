"""The whole design of §3-4.1 at one operating point, as data: what ``quad-offboard design`` prints.

:func:`plant_at` linearises the vehicle at a user's operating point (eq. 7-16, or the rate plant);
:func:`design_report` runs the plant checks (1)-(4) of §3.1, the interactor and K_p (eq. 52), the LDS
factors (eq. 18), the nominal gains (eq. 26-27), the closed-loop verification (eq. 25, 57-59) and the
state-tracking matching residual (eq. 21-23); :meth:`DesignReport.to_dict` is the JSON of the command.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.signal

from quad_offboard.design.checks import NOMINAL_CHECKS, CheckResult, plant_checks
from quad_offboard.design.closed_loop import (
    DEFAULT_TEST_POINTS,
    characteristic_polynomial_deviation,
    closed_loop_poles,
    gc_deviation,
    pole_scatter,
)
from quad_offboard.design.interactor import transformed_plant, triangular_interactor
from quad_offboard.design.lds import lds_decomposition, leading_principal_minors
from quad_offboard.design.matching import MatchingResult, decoupled_reference_model, matching_condition
from quad_offboard.design.nominal import DesignError, NominalDesign, high_frequency_gain, nominal_design
from quad_offboard.design.plant import LinearPlant, quadrotor_plant, rate_plant
from quad_offboard.vehicle.dynamics import (
    OperatingPoint,
    dynamics,
    euler_rates_to_body_rates,
    rate_plant_dynamics,
    trim_thrust,
)
from quad_offboard.vehicle.params import VehicleParams

PLANT_KINDS = ("thrust-torque", "rates")
#: Largest deviation of G_c(s) from xi_m^-1(s), and of the characteristic polynomial, accepted as verified.
VERIFY_TOL = 1e-9


@dataclass(frozen=True)
class OperatingPointSpec:
    """A user's operating point: attitude (rad), Euler-angle rates (rad/s), thrust |F_z| (N), Omega_r (rad/s).

    ``thrust=None`` means the trim thrust m g / (c_phi c_theta) at the given attitude.
    """

    phi: float = 0.0
    theta: float = 0.0
    psi: float = 0.0
    euler_rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thrust: float | None = None
    omega_r: float = 0.0


def plant_at(params: VehicleParams, spec: OperatingPointSpec = OperatingPointSpec(),
             kind: str = "thrust-torque") -> LinearPlant:
    """The linear plant of *kind* at *spec* (any point, equilibrium or not: eq. 8 keeps f(x_hat, u_hat))."""
    fz = trim_thrust(params, spec.phi, spec.theta) if spec.thrust is None else -abs(float(spec.thrust))
    if kind == "thrust-torque":
        x = np.zeros(12)
        x[3:6] = (spec.phi, spec.theta, spec.psi)
        x[9:12] = spec.euler_rates
        op = OperatingPoint(x=x, u=np.array([fz, 0.0, 0.0, 0.0]), omega_r=spec.omega_r)
        return quadrotor_plant(params, op)
    if kind == "rates":
        if spec.omega_r:
            raise DesignError("omega_r does not apply to the rate plant: the autopilot's rate loop absorbs "
                              "the gyroscopic moment; drop omega_r or use --plant thrust-torque")
        pqr = euler_rates_to_body_rates(spec.phi, spec.theta, np.asarray(spec.euler_rates, dtype=float))
        return rate_plant(params, psi=spec.psi, phi=spec.phi, theta=spec.theta, thrust=fz,
                          body_rates=tuple(float(v) for v in pqr))
    raise DesignError(f"unknown plant kind {kind!r}: choose one of {', '.join(PLANT_KINDS)}")


def operating_point_residual(params: VehicleParams, plant: LinearPlant, omega_r: float = 0.0) -> np.ndarray:
    """f(x_hat, u_hat) of eq. 8: zero at an equilibrium (hover), nonzero at a tilted or accelerating point."""
    if plant.kind == "rates":
        return rate_plant_dynamics(plant.x_hat, plant.u_hat, params)
    return dynamics(plant.x_hat, plant.u_hat, params, omega_r)


def transfer_column(plant: LinearPlant, j: int, tol: float = 1e-9) -> list[tuple[np.ndarray, np.ndarray]]:
    """G_ij(s) = num(s) / den(s) for every output i (eq. 48), from scipy.signal.ss2tf, reduced.

    Numerator coefficients below ``tol`` times the largest of the column are set to zero (rounding of
    e.g. cos(90 deg)), common powers of s removed, and remaining common roots (within 1e-6 relative)
    cancelled; ``num`` is ``[0.]`` for a zero entry.
    """
    nums, den = scipy.signal.ss2tf(plant.A, plant.B[:, j:j + 1], plant.C, np.zeros((plant.C.shape[0], 1)))
    big = float(np.max(np.abs(nums))) if nums.size else 0.0
    out = []
    for num in nums:
        num = np.where(np.abs(num) < tol * big, 0.0, num)
        out.append(_reduce(num, _clean(den, tol), tol))
    return out


def _reduce(num: np.ndarray, den: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    if not np.any(num):
        return np.array([0.0]), np.array([1.0])
    num, den = np.trim_zeros(num, "f"), np.trim_zeros(den, "f")
    while num.size > 1 and den.size > 1 and num[-1] == 0.0 and den[-1] == 0.0:
        num, den = num[:-1], den[:-1]
    zn, zd = list(np.roots(num)), list(np.roots(den))
    for z in list(zn):
        match = [k for k, p in enumerate(zd) if abs(p - z) <= 1e-6 * max(1.0, abs(z))]
        if match:
            zd.pop(match[0])
            zn.remove(z)
    gain = num[0] / den[0]
    num_c = gain * np.real_if_close(np.poly(zn), tol=1e6).real if zn else np.array([gain])
    den_c = np.real_if_close(np.poly(zd), tol=1e6).real if zd else np.array([1.0])
    return _clean(np.atleast_1d(num_c), tol), _clean(np.atleast_1d(den_c), tol)


def _clean(c: np.ndarray, tol: float) -> np.ndarray:
    c = np.asarray(c, dtype=float).copy()
    big = np.max(np.abs(c)) if c.size else 0.0
    c[np.abs(c) < tol * big] = 0.0
    return c


def format_polynomial(c: np.ndarray, var: str = "s", digits: int = 6) -> str:
    """'1.66667 s^2 + 4' style text of a coefficient array (highest power first)."""
    c = np.trim_zeros(np.asarray(c, dtype=float), "f")
    if c.size == 0:
        return "0"
    deg = c.size - 1
    terms = []
    for k, a in enumerate(c):
        if a == 0:
            continue
        pw = deg - k
        mag = f"{abs(a):.{digits}g}"
        if pw == 0:
            body = mag
        else:
            body = ("" if mag == "1" else mag + " ") + (var if pw == 1 else f"{var}^{pw}")
        terms.append(("-" if a < 0 else "+", body))
    text = ("-" if terms[0][0] == "-" else "") + terms[0][1]
    for sign, body in terms[1:]:
        text += f" {sign} {body}"
    return text


def format_transfer(num: np.ndarray, den: np.ndarray) -> str:
    """'490 / s^4' for (num, den); '0' for a zero entry."""
    n = format_polynomial(num)
    if n == "0":
        return "0"
    d = format_polynomial(den)
    if d == "1":
        return n
    n = f"({n})" if (" + " in n or " - " in n) else n
    d = f"({d})" if (" + " in d or " - " in d) else d
    return f"{n} / {d}"


@dataclass
class DesignReport:
    """Everything the design command shows. Fields that could not be computed hold ``None`` and the
    reason is in ``errors`` (keyed by the field name)."""

    plant: LinearPlant
    operating_point: OperatingPointSpec
    f_hat: np.ndarray | None
    checks: list[CheckResult]
    transfer: list[list[str]]
    degrees: list[int] | None = None
    Kp: np.ndarray | None = None
    minors: np.ndarray | None = None
    gamma: np.ndarray | None = None
    lds: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    design: NominalDesign | None = None
    poles: np.ndarray | None = None
    char_poly_deviation: float | None = None
    gc_deviation: float | None = None
    pole_scatter: float | None = None
    zeros: np.ndarray | None = None
    matching: MatchingResult | None = None
    matching_pole: float = -2.0
    interactor: str = "diagonal"
    T: np.ndarray | None = None
    errors: dict[str, str] = field(default_factory=dict)
    #: names of the original outputs y (rows of ``transfer`` and columns of T)
    transfer_names: tuple[str, ...] = ()

    @property
    def equilibrium(self) -> bool | None:
        """True when f(x_hat, u_hat) = 0 (eq. 8 reduces to the linear model without a drift term)."""
        if self.f_hat is None:
            return None
        return bool(np.max(np.abs(self.f_hat)) < 1e-9)

    @property
    def passed(self) -> bool:
        """The nominal design exists and verifies: conditions (1)-(3) hold, G_c = xi_m^-1 and the
        closed-loop characteristic polynomial is prod d_i(s) (zeros included), both to VERIFY_TOL."""
        return (self.design is not None and "design" not in self.errors and "interactor" not in self.errors
                and self.gc_deviation is not None and self.gc_deviation < VERIFY_TOL
                and self.char_poly_deviation is not None and self.char_poly_deviation < VERIFY_TOL)

    @property
    def mrac_ready(self) -> bool:
        """Also condition (4): K_p = L D S exists, as the adaptive law of eq. 28-44 needs."""
        return self.passed and self.lds is not None

    def to_dict(self) -> dict:
        """JSON-ready dict (matrices as nested lists, complex numbers as [re, im])."""
        p = self.plant
        d = self.design
        sub = _submatrices(p)
        out: dict = {
            "plant": p.kind,
            "state_names": list(p.state_names),
            "input_names": list(p.input_names),
            "output_names": list(p.output_names),
            "operating_point": {
                "phi_deg": float(np.degrees(self.operating_point.phi)),
                "theta_deg": float(np.degrees(self.operating_point.theta)),
                "psi_deg": float(np.degrees(self.operating_point.psi)),
                "euler_rates_deg_s": [float(np.degrees(v)) for v in self.operating_point.euler_rates],
                "omega_r": float(self.operating_point.omega_r),
                "x_hat": _list(p.x_hat),
                "u_hat": _list(p.u_hat),
            },
            "equilibrium": self.equilibrium,
            "f_at_operating_point": _list(self.f_hat) if self.f_hat is not None else None,
            "A": _list(p.A),
            "B": _list(p.B),
            "C": _list(p.C),
            **{k: _list(v) for k, v in sub.items()},
            "transfer_matrix": self.transfer,
            "interactor": self.interactor,
            "interactor_T": _list(self.T) if self.T is not None else None,
            "interactor_degrees": self.degrees,
            "high_frequency_gain": _list(self.Kp) if self.Kp is not None else None,
            "high_frequency_gain_det": float(np.linalg.det(self.Kp)) if self.Kp is not None else None,
            "leading_principal_minors": _list(self.minors) if self.minors is not None else None,
            "transmission_zeros": [[float(z.real), float(z.imag)] for z in self.zeros]
            if self.zeros is not None else None,
            "lds": None,
            "xi_m": [_list(c) for c in d.xi_m] if d else None,
            "K0": _list(d.K0) if d else None,
            "Kx": _list(d.Kx) if d else None,
            "Kr": _list(d.Kr) if d else None,
            "closed_loop_poles": [[float(z.real), float(z.imag)] for z in self.poles]
            if self.poles is not None else None,
            "closed_loop_pole_scatter": self.pole_scatter,
            "characteristic_polynomial_deviation": self.char_poly_deviation,
            "gc_deviation": self.gc_deviation,
            "gc_test_points": [[float(complex(s).real), float(complex(s).imag)] for s in DEFAULT_TEST_POINTS],
            "matching_residual": None,
            "checks": {c.name: bool(c.passed) for c in self.checks},
            "check_details": {c.name: c.detail for c in self.checks},
            "errors": dict(self.errors),
            "passed": self.passed,
            "mrac_ready": self.mrac_ready,
        }
        if self.lds is not None:
            L, D, S = self.lds
            out["lds"] = {"L": _list(L), "D": _list(D), "S": _list(S), "gamma": _list(self.gamma)}
        if self.matching is not None:
            m = self.matching
            out["matching_residual"] = m.residual
            out["matching"] = {
                "reference_model_pole": self.matching_pole, "residual": m.residual,
                "relative_residual": m.relative_residual, "rank_B": m.rank_B,
                "rank_required": m.rank_required,
                "rank_augmented": m.rank_augmented, "satisfiable": m.satisfiable,
                "row_residuals": dict(zip(p.state_names, map(float, m.row_residuals))),
            }
        return _finite_or_none(out)


def _finite_or_none(obj):
    """Replace inf/NaN floats by None so the dict is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite_or_none(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def _list(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def _submatrices(plant: LinearPlant) -> dict[str, np.ndarray]:
    """A_t, A_r, B_t, B_r of eq. 9-16 (thrust-torque plant only)."""
    if plant.kind != "thrust-torque" or plant.n != 12:
        return {}
    A, B = plant.A, plant.B
    return {"A_t": A[6:9, 3:6], "A_r": A[9:12, 9:12], "B_t": B[6:9, 0:1], "B_r": B[9:12, 1:4]}


def design_report(plant: LinearPlant, poles: Sequence[float] | float = -2.0,
                  gamma: Sequence[float] | float | None = None, params: VehicleParams | None = None,
                  spec: OperatingPointSpec | None = None, matching_pole: float = -2.0,
                  interactor: str = "diagonal") -> DesignReport:
    """Run the design of §3-4.1 on *plant*; failures are recorded in the report, not raised.

    *gamma* are the free LDS gains (default |Delta_i / Delta_i-1|, the paper's §4.2 choice).
    ``interactor="triangular"`` designs on the outputs y~ = T y of
    :func:`~quad_offboard.design.interactor.triangular_interactor` (tilted operating points); the
    report's plant is then the transformed one and ``T`` is set. G(s) is shown for the original y.
    """
    spec = spec or OperatingPointSpec()
    f_hat = operating_point_residual(params, plant, spec.omega_r) if params is not None else None
    columns = [transfer_column(plant, j) for j in range(plant.m)]
    transfer = [[format_transfer(*columns[j][i]) for j in range(plant.m)] for i in range(plant.C.shape[0])]
    errors: dict[str, str] = {}
    T = None
    original_names = tuple(plant.output_names)
    if interactor == "triangular":
        try:
            T, _ = triangular_interactor(plant)
            plant = transformed_plant(plant, T)
        except DesignError as exc:
            errors["interactor"] = str(exc)
    elif interactor != "diagonal":
        raise DesignError(f"unknown interactor {interactor!r}: choose 'diagonal' or 'triangular'")
    checks = plant_checks(plant)
    rep = DesignReport(plant=plant, operating_point=spec, f_hat=f_hat, checks=checks, transfer=transfer,
                       matching_pole=matching_pole, interactor=interactor, T=T, errors=errors,
                       transfer_names=original_names)
    by_name = {c.name: c for c in checks}
    zero_data = by_name["minimum_phase"].data.get("zeros")
    if by_name["minimum_phase"].passed or zero_data:
        rep.zeros = np.array([complex(re, im) for re, im in zero_data], dtype=complex)
    if by_name["full_rank_interactor"].passed:
        rep.degrees = list(by_name["full_rank_interactor"].data["degrees"])
        rep.Kp = high_frequency_gain(plant, rep.degrees)
        rep.minors = leading_principal_minors(rep.Kp)
    if rep.Kp is not None and by_name["leading_minors"].passed:
        try:
            rep.lds = lds_decomposition(rep.Kp, gamma)
            rep.gamma = np.abs(np.diag(rep.lds[1]))
        except DesignError as exc:
            rep.errors["lds"] = str(exc)
    failed = [c for c in checks if c.name in NOMINAL_CHECKS and not c.passed]
    if failed:
        rep.errors["design"] = f"plant check {failed[0].name!r} failed: {failed[0].detail}"
    else:
        try:
            d = nominal_design(plant, poles, rep.degrees, check=False)
        except DesignError as exc:
            rep.errors["design"] = str(exc)
        else:
            rep.design = d
            rep.poles = closed_loop_poles(d)
            zeros = rep.zeros if rep.zeros is not None else ()
            rep.char_poly_deviation = characteristic_polynomial_deviation(d, zeros)
            rep.gc_deviation = gc_deviation(d)
            rep.pole_scatter = pole_scatter(rep.poles, d, zeros)
    try:
        rep.matching = matching_condition(plant, decoupled_reference_model(plant, matching_pole))
    except (ValueError, np.linalg.LinAlgError) as exc:
        rep.errors["matching"] = str(exc)
    return rep
