"""A fast solver of the continuous algebraic Riccati equation (CARE) for the per-tick LQD gain.

Solves eq. 31 of Kim & Rock (2009) for the stabilising P = P^T >= 0::

    0 = A^T P + P A + Q - P B R^-1 B^T P,        K = R^-1 B^T P  (eq. 32)

with A (n, n), B (n, m), Q (n, n) symmetric PSD, R (m, m) symmetric PD. n = 14, m = 2 for LQD,
n = 4 for the CE baseline and for the filter ARE (the dual problem, F^T and H^T).

Method: Newton-Kleinman iterations warm-started from a stabilising gain K0 (the previous tick's).
Iteration k solves the Lyapunov equation of the closed loop ``A_k = A - B K_k``::

    A_k^T P_{k+1} + P_{k+1} A_k = -(Q + K_k^T R K_k),     K_{k+1} = R^-1 B^T P_{k+1}

with ONE real Schur decomposition ``A_k = U T U^T`` (LAPACK dgees; T's diagonal blocks give the
closed-loop eigenvalues, so the stability check is free) and LAPACK dtrsyl on
``T^T X + X T = -U^T W U``, ``P = U X U^T``. The CARE residual of the new iterate is, exactly,
``Res(P_{k+1}) = -(K_{k+1} - K_k)^T R (K_{k+1} - K_k)``, so the convergence test on the relative
residual costs two dot products. Without a warm start, with a warm start that does not stabilise A, or
without convergence in ``max_iter`` iterations, :func:`scipy.linalg.solve_continuous_are` is used.

Every returned solution is checked: relative residual (computed explicitly, not by the identity)
below ``check_tol`` and all closed-loop eigenvalues with negative real part. A failed check raises
:class:`CareError`; the caller decides the fallback (the controller holds its last good gain).
The stabilising shift ``A -> A - care_shift * I`` of docs/paper.md pitfall 3 is NOT applied here: the caller
passes the shifted A (see lqd_hil.control.controllers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg
from scipy.linalg import lapack

CareStatus = Literal["newton", "scipy"]


class CareError(ArithmeticError):
    """The CARE could not be solved to the required accuracy with a stabilising solution.

    ``reason`` is one of ``"scipy_failed"``, ``"residual"``, ``"unstable"``, ``"non_finite"``;
    ``residual`` the relative residual of the rejected solution (nan when there was none).
    """

    def __init__(self, reason: str, message: str, residual: float = float("nan")) -> None:
        self.reason = reason
        self.residual = residual
        super().__init__(f"CARE {reason}: {message}")


@dataclass(frozen=True, slots=True)
class CareResult:
    """A checked CARE solution: P (n, n), K = R^-1 B^T P (m, n), ``status`` the method that produced
    it, ``iterations`` the number of Lyapunov solves (0 for scipy), ``residual`` the relative residual
    ``||Res||_F / (2 ||A^T P||_F + ||Q||_F + ||P B R^-1 B^T P||_F)``, ``max_real_eig`` the largest real
    part of the closed-loop eigenvalues (1/s, < 0). For scipy they are those of ``A - B K``; for
    Newton-Kleinman those of the last Schur form, ``A - B K_prev`` with K_prev the iterate before K,
    which differs from K by the last (converged) step; by Kleinman's theorem a stabilising K_prev
    gives a stabilising K."""

    P: np.ndarray
    K: np.ndarray
    status: CareStatus
    iterations: int
    residual: float
    max_real_eig: float


def _no_sort(_re: float, _im: float) -> int:  # dgees needs a select callback even with sort_t=0
    return 0


def _check_shapes(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray) -> None:
    n, m = b.shape if b.ndim == 2 else (-1, -1)
    if a.ndim != 2 or a.shape != (n, n):
        raise ValueError(f"A must be (n, n) and B (n, m); got A {a.shape}, B {b.shape}")
    if q.shape != (n, n):
        raise ValueError(f"Q must be ({n}, {n}), got {q.shape}")
    if r.shape != (m, m):
        raise ValueError(f"R must be ({m}, {m}), got {r.shape}")


def _fro(a: np.ndarray) -> float:
    """Frobenius norm, one BLAS call (np.linalg.norm costs several)."""
    return math.sqrt(float(np.vdot(a, a)))


def _relative_residual(a: np.ndarray, q: np.ndarray, q_norm: float, p: np.ndarray, quad: np.ndarray) -> float:
    """Relative CARE residual; ``quad`` = P B R^-1 B^T P = K^T R K (n, n), ``q_norm`` = ||Q||_F."""
    atp = a.T @ p
    res = atp + atp.T
    res += q
    res -= quad
    scale = 2.0 * _fro(atp) + q_norm + _fro(quad)
    return _fro(res) / scale if scale > 0.0 else _fro(res)


def lyapunov_schur(t: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Solve ``A_c^T P + P A_c = -W`` given the real Schur form ``A_c = U T U^T``, P (n, n).

    T is quasi-upper-triangular (dgees), so ``T^T X + X T = -U^T W U`` is one dtrsyl call. P is
    symmetric up to rounding (not re-symmetrised here).
    """
    x, scale, info = lapack.dtrsyl(t, t, u.T @ w @ u, trana="T", tranb="N", isgn=1, overwrite_c=1)
    if info < 0:  # pragma: no cover - argument error, a programming bug
        raise ValueError(f"dtrsyl argument {-info} invalid")
    p = u @ x @ u.T
    p *= -1.0 / scale
    return p


def solve_care(
    a: np.ndarray,
    b: np.ndarray,
    q: np.ndarray,
    r: np.ndarray,
    k0: np.ndarray | None = None,
    *,
    tol: float = 1e-9,
    max_iter: int = 12,
    check_tol: float = 1e-8,
) -> CareResult:
    """Stabilising solution of ``0 = A^T P + P A + Q - P B R^-1 B^T P`` (eq. 31), checked.

    ``k0`` (m, n): a warm-start gain, normally the previous tick's K. Newton-Kleinman converges when
    the identity residual ``||dK^T R dK||_F / (||Q||_F + ||K^T R K||_F)`` drops below ``tol``; the
    returned residual is recomputed explicitly and must be below ``check_tol``. Raises
    :class:`CareError` when neither Newton-Kleinman nor scipy gives a checked solution, ValueError
    on mismatched shapes.
    """
    _check_shapes(a, b, q, r)
    if k0 is not None and k0.shape != (b.shape[1], a.shape[0]):
        raise ValueError(f"K0 must be {(b.shape[1], a.shape[0])}, got {k0.shape}")
    r_chol, info = lapack.dpotrf(r, lower=1, clean=1)
    if info != 0:
        raise ValueError(f"R must be symmetric positive definite (Cholesky failed, info {info})")
    l_inv_bt, _ = lapack.dtrtrs(r_chol, b.T, lower=1)  # L^-1 B^T (m, n)
    r_inv_bt, _ = lapack.dtrtrs(r_chol, l_inv_bt, lower=1, trans=1)  # R^-1 B^T = L^-T L^-1 B^T
    q_norm = _fro(q)
    if k0 is not None:
        newton = _newton_kleinman(a, q, q_norm, r_chol.T @ k0, l_inv_bt, tol, max_iter)
        if newton is not None:
            p, quad, iterations, max_eig = newton
            k = r_inv_bt @ p
            residual = _relative_residual(a, q, q_norm, p, quad)
            if residual <= check_tol and max_eig < 0.0:
                return CareResult(p, k, "newton", iterations, residual, max_eig)
    return _solve_scipy(a, b, q, r, r_inv_bt, check_tol)


def _newton_kleinman(
    a: np.ndarray,
    q: np.ndarray,
    q_norm: float,
    m_k: np.ndarray,
    l_inv_bt: np.ndarray,
    tol: float,
    max_iter: int,
) -> tuple[np.ndarray, np.ndarray, int, float] | None:
    """Newton-Kleinman from the gain K_0 given as ``m_k`` = L^T K_0 (m, n), R = L L^T,
    ``l_inv_bt`` = L^-1 B^T (m, n).

    Returns (P, K^T R K, iterations, max Re eig(A - B K_last)) or None: not stabilising,
    not finite or not converged. Works on M = L^T K throughout: ``B K = (L^-1 B^T)^T M``,
    ``K^T R K = M^T M`` and ``M_{k+1} = L^-1 B^T P_{k+1}``, so K itself (= L^-T M) is formed
    once, by the caller. The identity residual ||dK^T R dK||_F is bounded above by ||dM||_F^2
    (converged when that bound passes).
    """
    inv_sqrt_m = 1.0 / math.sqrt(m_k.shape[0])
    bt_t = l_inv_bt.T
    for it in range(1, max_iter + 1):
        t, _sdim, wr, _wi, u, _work, info = lapack.dgees(
            _no_sort, a - bt_t @ m_k, compute_v=1, sort_t=0, overwrite_a=1
        )
        if info != 0:
            return None
        max_eig = float(wr.max())
        if not max_eig < 0.0:  # also catches nan
            return None
        p = lyapunov_schur(t, u, q + m_k.T @ m_k)
        m_new = l_inv_bt @ p
        m_dk = m_new - m_k
        m_k = m_new
        # Conservative bounds, no products: ||dK^T R dK||_F <= tr = ||dM||_F^2, and for the
        # PSD rank-m K^T R K, ||.||_F >= tr / sqrt(m) = ||M||_F^2 / sqrt(m).
        res_bound = float(np.vdot(m_dk, m_dk))
        quad_bound = float(np.vdot(m_k, m_k)) * inv_sqrt_m
        if not math.isfinite(res_bound + quad_bound):
            return None
        if res_bound <= tol * (q_norm + quad_bound):
            p = 0.5 * (p + p.T)
            return p, m_k.T @ m_k, it, max_eig
    return None


def _solve_scipy(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, r_inv_bt: np.ndarray, check_tol: float
) -> CareResult:
    try:
        p = scipy.linalg.solve_continuous_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise CareError("scipy_failed", str(exc)) from None
    if not np.all(np.isfinite(p)):
        raise CareError("non_finite", "scipy returned a non-finite P")
    p = 0.5 * (p + p.T)
    k = r_inv_bt @ p
    residual = _relative_residual(a, q, _fro(q), p, k.T @ (r @ k))
    max_eig = float(np.linalg.eigvals(a - b @ k).real.max())
    if not residual <= check_tol:
        raise CareError("residual", f"relative residual {residual:.3g} > {check_tol:.3g}", residual)
    if not max_eig < 0.0:
        raise CareError("unstable", f"closed-loop eigenvalue with real part {max_eig:.3g} >= 0", residual)
    return CareResult(p, k, "scipy", 0, residual, max_eig)
