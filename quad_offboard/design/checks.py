"""The plant assumptions (1)-(4) of §3.1, each as a check with a diagnostic a person can act on.

(1) (A_p, B_p) controllable and (A_p, C) observable;
(2) all zeros of G(s) have negative real parts (minimum phase);
(3) G(s) has full rank with the known diagonal interactor xi(s) = diag{s^l_i} (K_p finite, nonsingular);
(4) all leading principal minors Delta_i of K_p are nonzero, with known signs (they fix D of eq. 18).

Each function returns a :class:`CheckResult`; :func:`plant_checks` runs them all and
:func:`require_plant_checks` raises :class:`DesignError` with the message of the first failure.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from quad_offboard.design.errors import DesignError
from quad_offboard.design.lds import lds_input_order, leading_principal_minors
from quad_offboard.design.markov import high_frequency_gain, interactor_degrees
from quad_offboard.design.plant import LinearPlant

#: The checks the nominal design (eq. 24-27) needs; "leading_minors" (4) is for the LDS of the adaptive law.
NOMINAL_CHECKS = ("controllable", "observable", "minimum_phase", "full_rank_interactor")

#: Relative tolerance for numerical ranks (singular values below RANK_TOL * largest are zero).
RANK_TOL = 1e-9


@dataclass(frozen=True)
class CheckResult:
    """Outcome of one plant check: ``name``, ``passed`` and a ``detail`` sentence with the numbers."""

    name: str
    passed: bool
    detail: str
    data: dict = field(default_factory=dict, compare=False, repr=False)


def _numerical_rank(M: np.ndarray, tol: float = RANK_TOL) -> tuple[int, np.ndarray, np.ndarray]:
    """Rank of *M* from its SVD, with the singular values and left singular vectors."""
    U, sv, _ = np.linalg.svd(M)
    if sv.size == 0 or sv[0] == 0.0:
        return 0, sv, U
    return int(np.sum(sv > tol * sv[0])), sv, U


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """[B, A B, ..., A^{n-1} B] with each block scaled to unit norm (same rank, better conditioned)."""
    n = A.shape[0]
    blocks, blk = [], B.astype(float)
    for _ in range(n):
        norm = np.linalg.norm(blk)
        blocks.append(blk / norm if norm > 0 else blk)
        blk = A @ (blocks[-1])
    return np.hstack(blocks)


def _weakest_states(vec: np.ndarray, names: Sequence[str], k: int = 3) -> str:
    order = np.argsort(-np.abs(vec))[:k]
    return ", ".join(f"{names[j]}" for j in order if abs(vec[j]) > 1e-3)


def controllability(plant: LinearPlant) -> CheckResult:
    """Condition (1a): rank of the controllability matrix of (A_p, B_p), "rank r of n"."""
    n = plant.n
    zero_cols = [plant.input_names[j] for j in range(plant.m) if not np.any(plant.B[:, j])]
    rank, sv, U = _numerical_rank(controllability_matrix(plant.A, plant.B))
    detail = f"controllability matrix [B, AB, ..., A^{n - 1}B] has rank {rank} of {n}"
    if rank < n:
        # left singular vectors of the missing directions: states no input can move
        directions = [_weakest_states(U[:, j], plant.state_names) for j in range(rank, n)]
        detail += (f": {n - rank} uncontrollable direction(s), along {'; '.join(directions)}. "
                   "Give an input authority over these states (check the B_p columns")
        detail += f" - input(s) {', '.join(zero_cols)} act on nothing)" if zero_cols else ")"
    return CheckResult("controllable", rank == n, detail, {"rank": rank, "n": n})


def observability(plant: LinearPlant) -> CheckResult:
    """Condition (1b): rank of the observability matrix of (A_p, C), "rank r of n"."""
    n = plant.n
    rank, sv, U = _numerical_rank(controllability_matrix(plant.A.T, plant.C.T))
    detail = f"observability matrix [C; CA; ...; CA^{n - 1}] has rank {rank} of {n}"
    if rank < n:
        directions = [_weakest_states(U[:, j], plant.state_names) for j in range(rank, n)]
        detail += (f": {n - rank} unobservable direction(s), along {'; '.join(directions)}. "
                   "Add an output that sees these states, or remove them from the model")
    return CheckResult("observable", rank == n, detail, {"rank": rank, "n": n})


def rosenbrock_pencil(plant: LinearPlant) -> tuple[np.ndarray, np.ndarray]:
    """(M, N) with M = [[A, B], [C, 0]], N = [[I, 0], [0, 0]]: z is a zero iff M - z N loses rank."""
    n, m, p = plant.n, plant.m, plant.C.shape[0]
    M = np.block([[plant.A, plant.B], [plant.C, np.zeros((p, m))]])
    N = np.zeros_like(M)
    N[:n, :n] = np.eye(n)
    return M, N


def normal_rank(plant: LinearPlant, rng_seed: int = 0) -> int:
    """Normal rank of G(s): its rank at a generic complex s (two random points, the larger)."""
    rng = np.random.default_rng(rng_seed)
    ranks = []
    for _ in range(2):
        s = complex(rng.uniform(0.5, 2.0), rng.uniform(0.5, 2.0))
        G = plant.transfer_matrix(s)
        ranks.append(_numerical_rank(G, 1e-8)[0])
    return max(ranks)


def transmission_zeros(plant: LinearPlant, tol: float = 1e-8) -> np.ndarray:
    """Finite zeros of G(s): generalized eigenvalues of the Rosenbrock pencil (M, N) (QZ, scipy.linalg.eig).

    Eigenvalues with |beta| <= tol |alpha| are infinite and dropped. The result includes any input- or
    output-decoupling zeros (hidden modes), which is what condition (2) must also exclude. Raises
    :class:`DesignError` if G(s) is rank deficient for every s (the zeros are then undefined).
    """
    m = plant.m
    if plant.C.shape[0] != m:
        raise DesignError(f"G(s) is {plant.C.shape[0]} x {m}: the zeros checked here (and the design of "
                          "eq. 24-27) need a square plant, as many outputs as inputs")
    rank = normal_rank(plant)
    if rank < m:
        raise DesignError(
            f"G(s) has normal rank {rank} of {m}: some combination of inputs never reaches the outputs, "
            "so the transmission zeros are undefined (every s is a zero)"
        )
    M, N = rosenbrock_pencil(plant)
    (alpha, beta), = [scipy.linalg.eig(M, N, right=False, homogeneous_eigvals=True)]
    finite = np.abs(beta) > tol * np.maximum(np.abs(alpha), 1.0)
    z = alpha[finite] / beta[finite]
    return np.sort_complex(z)


def minimum_phase(plant: LinearPlant, degrees: Sequence[int] | None = None,
                  margin: float = 1e-9) -> CheckResult:
    """Condition (2): every zero of G(s) in the open left half plane (Re z < -margin)."""
    try:
        z = transmission_zeros(plant)
    except DesignError as exc:
        return CheckResult("minimum_phase", False, str(exc), {"zeros": []})
    expected = None
    if degrees is not None:
        expected = plant.n - int(sum(degrees))
    bad = [zz for zz in z if zz.real >= -margin]
    if z.size == 0:
        detail = "G(s) has no finite transmission zeros"
    else:
        detail = f"{z.size} transmission zero(s) at {_fmt_complex(z)}"
    if expected is not None:
        detail += f" (n - sum(l_i) = {plant.n} - {sum(degrees)} = {expected} expected)"
    if bad:
        detail += (f"; {len(bad)} not in the open left half plane ({_fmt_complex(np.array(bad))}): the "
                   "output-tracking design would cancel them and leave an unstable or undamped internal "
                   "mode. Choose other outputs (e.g. measure at the centre of gravity) so that all zeros "
                   "are stable")
    else:
        detail += "; all in the open left half plane" if z.size else "; nothing to cancel"
    return CheckResult("minimum_phase", not bad, detail,
                       {"zeros": [[float(zz.real), float(zz.imag)] for zz in z], "expected_count": expected})


def full_rank_with_interactor(plant: LinearPlant, degrees: Sequence[int] | None = None) -> CheckResult:
    """Condition (3): G(s) full rank and K_p = lim xi(s) G(s) finite and nonsingular (eq. 52)."""
    m = plant.m
    if plant.C.shape[0] != m:
        return CheckResult("full_rank_interactor", False,
                           f"G(s) is {plant.C.shape[0]} x {m}: the design of eq. 24-27 needs a square plant "
                           "(as many outputs as inputs); add or remove outputs (rows of C)",
                           {"normal_rank": None})
    rank = normal_rank(plant)
    if rank < m:
        return CheckResult("full_rank_interactor", False,
                           f"G(s) has normal rank {rank} of {m}: no interactor matrix exists. Each output "
                           "needs an independent input path (look for a zero input column or two outputs "
                           "that see the same input combination)", {"normal_rank": rank})
    try:
        degrees = list(degrees) if degrees is not None else interactor_degrees(plant)
    except DesignError as exc:
        return CheckResult("full_rank_interactor", False, str(exc), {"normal_rank": rank})
    Kp = high_frequency_gain(plant, degrees)
    # condition number of K_p with unit-norm rows: row scales (1/m against g/J_x) do not count as singularity
    norms = np.linalg.norm(Kp, axis=1)
    sv = np.linalg.svd(Kp / np.where(norms > 0, norms, 1.0)[:, None], compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 and np.all(norms > 0) else float("inf")
    # xi(s) G(s) = K_p + O(1/s) holds by construction: row i of G(s) = sum_k c_i A^(k-1) B s^-k and l_i is
    # the first k with a nonzero Markov parameter, so the limit is finite; only its rank is in question.
    passed = bool(cond < 1e12)
    detail = (f"G(s) rank {rank} of {m}; xi(s) = diag{{{', '.join(f's^{l}' for l in degrees)}}}; "
              f"K_p = lim xi(s) G(s) has det {np.linalg.det(Kp):.8g}, condition number {cond:.3g} "
              "(rows scaled to unit norm)")
    if cond >= 1e12:
        detail += ": K_p is singular, a diagonal interactor does not apply. "
        detail += _dependent_rows(plant, Kp, degrees)
    return CheckResult("full_rank_interactor", passed, detail,
                       {"normal_rank": rank, "degrees": degrees, "det": float(np.linalg.det(Kp)),
                        "cond": cond})


def _dependent_rows(plant: LinearPlant, Kp: np.ndarray, degrees: Sequence[int]) -> str:
    """Which rows of a singular K_p are combinations of the others, and which inputs they share."""
    _, R, piv = scipy.linalg.qr(Kp.T, pivoting=True)
    diag = np.abs(np.diag(R))
    rank = int(np.sum(diag > 1e-9 * max(diag[0], 1e-300)))
    names = plant.output_names
    indep = [names[i] for i in sorted(piv[:rank])]
    dep = [names[i] for i in sorted(piv[rank:])]
    big = 1e-12 * np.max(np.abs(Kp))
    used = [plant.input_names[j] for j in range(plant.m) if np.any(np.abs(Kp[:, j]) > big)]
    msg = (f"K_p has rank {rank} of {plant.m}: rows {', '.join(dep)} are combinations of rows "
           f"{', '.join(indep)}; at the interactor degrees {list(degrees)} the outputs reach only the inputs "
           f"{', '.join(used)}.")
    tilted = plant.kind in ("thrust-torque", "rates") and np.any(np.abs(plant.x_hat[3:5]) > 1e-9)
    if tilted:
        msg += (" At a tilted operating point the thrust F_z moves x and y directly (relative degree 2), "
                "as it moves z: design at a level point (phi = theta = 0) or use the lower-triangular "
                "interactor xi(s) = diag{s^l_i} T (quad-offboard design --interactor triangular)")
    else:
        msg += (" Choose outputs that each reach an independent input combination, or try the "
                "lower-triangular interactor (--interactor triangular)")
    return msg


def leading_minors_check(Kp: np.ndarray, rel_tol: float = 1e-10,
                         input_names: Sequence[str] | None = None) -> CheckResult:
    """Condition (4): Delta_1..Delta_m of K_p nonzero; their signs (and those of eq. 18) reported."""
    minors = leading_principal_minors(Kp)
    scale = max(1.0, float(np.max(np.abs(Kp))))
    zero = [i + 1 for i, d in enumerate(minors) if abs(d) <= rel_tol * scale ** (i + 1)]
    shown = ", ".join(f"Delta_{i + 1} = {d:.8g} ({'+' if d > 0 else '-' if d < 0 else '0'})"
                      for i, d in enumerate(minors))
    if zero:
        detail = (f"{shown}: Delta_{zero[0]} is zero, so K_p has no LDS decomposition (eq. 18). Reorder the "
                  "outputs or inputs so that every leading block of K_p is nonsingular")
        perm = lds_input_order(Kp)
        if perm is not None:
            detail += f" (e.g. inputs in the order {[input_names[j] for j in perm] if input_names else perm})"
        signs = []
    else:
        prev = np.concatenate([[1.0], minors[:-1]])
        signs = [int(np.sign(d)) for d in minors / prev]
        detail = f"{shown}; signs of D (eq. 18) sign(Delta_i/Delta_i-1) = {signs}"
    return CheckResult("leading_minors", not zero, detail,
                       {"minors": [float(d) for d in minors], "d_signs": signs})


def plant_checks(plant: LinearPlant, degrees: Sequence[int] | None = None) -> list[CheckResult]:
    """All conditions (1)-(4) of §3.1 for *plant*, in order."""
    results = [controllability(plant), observability(plant)]
    rank_check = full_rank_with_interactor(plant, degrees)
    if degrees is None and rank_check.passed:
        degrees = rank_check.data["degrees"]
    results.append(minimum_phase(plant, degrees))
    results.append(rank_check)
    if rank_check.passed:
        Kp = high_frequency_gain(plant, degrees)
        results.append(leading_minors_check(Kp, input_names=plant.input_names))
    else:
        results.append(CheckResult("leading_minors", False,
                                   "not evaluated: K_p does not exist (condition (3) failed)"))
    return results


def require_plant_checks(results: Sequence[CheckResult]) -> None:
    """Raise :class:`DesignError` with the detail of the first failed check."""
    for r in results:
        if not r.passed:
            raise DesignError(f"plant check {r.name!r} failed: {r.detail}")


def _fmt_complex(z: np.ndarray) -> str:
    out = []
    for zz in z:
        if abs(zz.imag) < 1e-9 * max(1.0, abs(zz)):
            out.append(f"{zz.real:.6g}")
        else:
            out.append(f"{zz.real:.6g}{zz.imag:+.6g}j")
    return ", ".join(out)
