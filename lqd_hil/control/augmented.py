"""The augmented system of Kim & Rock (2009), eqs. 17-28: xi = [x; lambda] (14 states).

``x = [rho, beta, psi, V]`` (m, rad, rad, m/s) is the estimated state, ``lambda`` (10,) the
uncertainty state of eq. 17 (the lower triangle of S row by row, ``P = S S^T``), ``u = [delta, V_c]``
(rad, m/s). Eq. 24::

    xi_dot = eta(xi, u) = [f(x, u); g(x, lambda, u)]

with f the model of eq. 34 and g the lower-triangular square-root covariance derivative of eq. 27::

    S_dot = S Phi(M)                                                             (eq. 27)
    M = S^-1 F S + S^T F^T S^-T - S^T H_m^T R_c^-1 H_m S + S^-1 Q S^-T          (eq. 28)

``Phi`` is the *corrected* ``[.]^{+/2}`` of docs/paper.md: strict LOWER part plus half the diagonal (the
paper prints the strict upper part, which breaks the triangularity of S). M is symmetric, so
``Phi(M) + Phi(M)^T = M`` and ``S_dot S^T + S S_dot^T = F P + P F^T + Q - P H_m^T R_c^-1 H_m P``
(eq. 23). ``F = df/dx`` with rho floored (model.jac_x), ``Q = Q_e`` the continuous process noise
density (4, 4), ``R_c = R_e * dt`` the per-sample measurement variances turned into a continuous
density (one sample per control tick of ``dt`` s), ``H_m`` the measured rows of H (eq. 36): the camera
row is dropped while the target is outside the camera's view.

The controller's linear model (eq. 31): ``A`` (14, 14) and ``B`` (14, 2). Its x rows are the
state-dependent-coefficient factorisation of f (model.sdc; docs/paper.md, pitfall 1: "raw Jacobians make the
gain chatter"); its lambda rows are the exact analytic Jacobians of g with respect to x, lambda and u,
computed as directional derivatives through ``S^-1`` (``d(S^-1) = -S^-1 dS S^-1``) with the linear
operator Phi; F's derivatives come from model.jac_x_derivative_entries.

Vectorisation convention used internally: ``vec`` is column-major, ``vec(X)[i + 4 j] = X[i, j]``, so
``vec(A X B) = kron(B^T, A) vec(X)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack

from lqd_hil.config import Config
from lqd_hil.estimation.estimate import TRIL_COLS, TRIL_ROWS
from lqd_hil.model import JAC_X_VARYING_COLS, JAC_X_VARYING_ROWS, N_U, N_X, DockingModel, H

#: Number of uncertainty states n(n+1)/2 (eq. 17) and of augmented states n(n+3)/2 (eq. 20).
N_LAM = N_X * (N_X + 1) // 2
N_XI = N_X + N_LAM

#: Weights of the corrected [.]^{+/2} operator: 1 strictly below the diagonal, 1/2 on it, 0 above.
PHI_LOWER = np.tril(np.ones((N_X, N_X)), -1) + 0.5 * np.eye(N_X)

# Column-major vec index of each lambda entry, and the transpose permutation of vec.
_SEL = TRIL_ROWS + N_X * TRIL_COLS
_VQ, _VR = np.divmod(np.arange(N_X * N_X), N_X)  # v = i + 4 j: quotient j, remainder i
_TRANSPOSE = _VR * N_X + _VQ  # vec(X^T)[i + 4 j] = X[j, i] = vec(X)[j + 4 i]
_PHI_VEC = PHI_LOWER.T.reshape(-1)  # PHI_LOWER in column-major vec order
# dS Phi(M) along dS = E_rc, at tril entry (i, j): delta_ir Phi(M)[c, j]. Row m' = (i, j), column
# m = (r, c) of the (10, 10) block: a constant mask and the flat index of Phi(M)[c, j].
_SAME_ROW = (TRIL_ROWS[:, None] == TRIL_ROWS[None, :]).astype(float)
_PHI_M_AT = N_X * TRIL_COLS[None, :] + TRIL_COLS[:, None]  # (10, 10)
# The Kronecker operators restricted to the lambda entries, as flat (C-order) indices into their
# 4x4 factors, built once: for row v = i_v + 4 j_v and lambda entry m = (r_m, c_m),
# kron(I, X)[v, m] = [j_v == c_m] X[i_v, r_m] and kron(Y, Z)[v, m] = Y[j_v, c_m] Z[i_v, r_m]
# (the same entries as ``kron(.)[:, _SEL]``, without the 16x16); kron(I, S)[_SEL] is the former's
# transpose. ``X.take(idx)`` is X[idx // 4, idx % 4].
_KI = _VR[:, None].repeat(N_LAM, 1)  # i_v (16, 10)
_KJ = _VQ[:, None].repeat(N_LAM, 1)  # j_v (16, 10)
_KR = TRIL_ROWS[None, :].repeat(N_X * N_X, 0)  # r_m (16, 10)
_KC = TRIL_COLS[None, :].repeat(N_X * N_X, 0)  # c_m (16, 10)
_K_SAME_COL = (_KJ == _KC).astype(float)
_AT_IR = N_X * _KI + _KR  # X[i_v, r_m]
_AT_JC = N_X * _KJ + _KC  # X[j_v, c_m]
# vec(Phi(X + X^T)) = _SYM_PHI vec(X) (16, 16), constant.
_SYM_PHI = _PHI_VEC[:, None] * (np.eye(N_X * N_X) + np.eye(N_X * N_X)[_TRANSPOSE])
# g's rows along vec(X) = vec(dM)/2: G(S) = kron(I, S)[_SEL] _SYM_PHI (10, 16), linear in S:
# G(S).ravel() = _G_OF_S @ S.ravel(), (160, 16).
_G_OF_S = np.stack(
    [((np.eye(N_X * N_X)[f].reshape(N_X, N_X)[_KR, _KI] * _K_SAME_COL).T @ _SYM_PHI).ravel()
     for f in range(N_X * N_X)], axis=1)
# kron(S^T, S^-1)[v, w] = S[c_w, j_v] S^-1[i_v, r_w] for v = i_v + 4 j_v and the entries
# w = (r_w, c_w) of F that vary (model.JAC_X_VARYING), (16, 8): vec(S^-1 dF S) for those dF.
_F_S = N_X * JAC_X_VARYING_COLS[None, :] + _VQ[:, None]  # S[c_w, j_v]
_F_S_INV = N_X * _VR[:, None] + JAC_X_VARYING_ROWS[None, :]  # S^-1[i_v, r_w]


def phi_lower(u: np.ndarray) -> np.ndarray:
    """The corrected ``[U]^{+/2}`` (docs/paper.md): strict lower part of U plus half its diagonal, (4, 4)."""
    return u * PHI_LOWER


def uncertainty_weight(state_weight: np.ndarray) -> np.ndarray:
    """W_c of eq. 19 (10, 10) from Q_c (4, 4), so that ``lambda^T W_c lambda = tr(Q_c S S^T)`` (eq. 12).

    Entry ((j, k), (l, m)) is ``Q_c[j, l]`` if k == m else 0; for a diagonal Q_c this is eq. 19
    (s_jk weighted by q_jj). Q_c must be symmetric (4, 4).
    """
    qc = np.asarray(state_weight, dtype=float)
    if qc.shape != (N_X, N_X) or not np.allclose(qc, qc.T):
        raise ValueError(f"Q_c must be a symmetric (4, 4) matrix, got shape {qc.shape}")
    same_col = TRIL_COLS[:, None] == TRIL_COLS[None, :]
    return np.where(same_col, qc[TRIL_ROWS[:, None], TRIL_ROWS[None, :]], 0.0)


def augmented_weight(state_weight: np.ndarray) -> np.ndarray:
    """Q_a = blkdiag(Q_c, W_c) of eq. 21, (14, 14)."""
    qa = np.zeros((N_XI, N_XI))
    qa[:N_X, :N_X] = state_weight
    qa[N_X:, N_X:] = uncertainty_weight(state_weight)
    return qa


@dataclass(frozen=True, slots=True)
class AugmentedSystem:
    """eta = [f; g] of eq. 24 and its linear model (A, B) for eq. 31.

    ``process_noise`` Q_e (4, 4) continuous density; ``measurement_density`` the diagonal (3,) of
    R_c = R_e * dt (rad^2 s, rad^2 s, (m/s)^2 s) for z = [beta - psi, psi, V].
    """

    model: DockingModel
    process_noise: np.ndarray
    measurement_density: np.ndarray
    _info_cam: np.ndarray = field(init=False, repr=False)
    _info_nocam: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        q = np.array(self.process_noise, dtype=float)
        r = np.array(self.measurement_density, dtype=float)
        if q.shape != (N_X, N_X) or not np.allclose(q, q.T) or np.any(np.linalg.eigvalsh(q) < 0.0):
            raise ValueError(f"process_noise must be a symmetric PSD (4, 4) matrix, got {q!r}")
        if r.shape != (3,) or not np.all(np.isfinite(r)) or np.any(r <= 0.0):
            raise ValueError(f"measurement_density must be 3 positive numbers, got {r!r}")
        q.flags.writeable = False
        r.flags.writeable = False
        object.__setattr__(self, "process_noise", q)
        object.__setattr__(self, "measurement_density", r)
        # C = H_m^T R_c^-1 H_m, with and without the camera row (row 0 of H).
        info = H.T @ (H / r[:, None])
        info_nocam = H[1:].T @ (H[1:] / r[1:, None])
        info.flags.writeable = False
        info_nocam.flags.writeable = False
        object.__setattr__(self, "_info_cam", info)
        object.__setattr__(self, "_info_nocam", info_nocam)

    @classmethod
    def from_config(cls, cfg: Config) -> AugmentedSystem:
        """Q = Q_e, R_c = R_e * dt with dt the control period (one measurement per tick)."""
        dt = cfg.controller.dt_s
        r_c = np.asarray(cfg.estimator.measurement_noise) * dt
        return cls(DockingModel.from_config(cfg), cfg.estimator.Q, r_c)

    def information(self, camera_in_view: bool) -> np.ndarray:
        """H_m^T R_c^-1 H_m (4, 4), in 1/(unit^2 s): the measurement information rate."""
        return self._info_cam if camera_in_view else self._info_nocam

    def m_matrix(
        self, x: np.ndarray, s: np.ndarray, u: np.ndarray, camera_in_view: bool = True
    ) -> np.ndarray:
        """M of eq. 28 (4, 4), symmetric, at estimate x (4,), lower-triangular S (4, 4), input u (2,)."""
        s_inv = _tri_inv(s)
        n = s_inv @ self.model.jac_x(x, u) @ s
        return n + n.T - s.T @ self.information(camera_in_view) @ s + s_inv @ self.process_noise @ s_inv.T

    def s_dot(self, x: np.ndarray, s: np.ndarray, u: np.ndarray, camera_in_view: bool = True) -> np.ndarray:
        """S_dot = S Phi(M) of eq. 27 (4, 4), lower-triangular, in the units of S per second."""
        return s @ phi_lower(self.m_matrix(x, s, u, camera_in_view))

    def g(self, x: np.ndarray, lam: np.ndarray, u: np.ndarray, camera_in_view: bool = True) -> np.ndarray:
        """g of eq. 24: lambda_dot (10,) in eq. 17's order, from x (4,), lambda (10,), u (2,)."""
        s = np.zeros((N_X, N_X))
        s[TRIL_ROWS, TRIL_COLS] = lam
        return self.s_dot(x, s, u, camera_in_view)[TRIL_ROWS, TRIL_COLS]

    def eta(self, xi: np.ndarray, u: np.ndarray, camera_in_view: bool = True) -> np.ndarray:
        """eta(xi, u) = [f(x, u); g(x, lambda, u)] of eq. 24, (14,)."""
        return np.concatenate([self.model.f(xi[:N_X], u), self.g(xi[:N_X], xi[N_X:], u, camera_in_view)])

    def g_jacobians(
        self, x: np.ndarray, s: np.ndarray, u: np.ndarray, camera_in_view: bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact Jacobians of g: ``(dg/dx (10, 4), dg/dlambda (10, 10), dg/du (10, 2))``.

        Directional derivative of eq. 27 along dS (lower-triangular) with F fixed::

            dS_dot = dS Phi(M) + S Phi(dM)
            dM = dN + dN^T - (X + X^T) - (Z + Z^T),   N = S^-1 F S
            dN = -S^-1 dS N + S^-1 F dS,  X = S^T C dS,  Z = S^-1 dS Y,  Y = S^-1 Q S^-T

        and along dF = dF/dx_k or dF/du_j with S fixed: ``dM = D + D^T``, ``D = S^-1 dF S``.
        All directions at once as Kronecker operators on column-major vecs: the ten dS directions
        (16, 10) and the six dF directions (16, 6) through one (10, 16) operator
        ``kron(I, S)[lambda rows] Phi(X + X^T)`` (Phi of the symmetrised direction, times S).
        """
        model = self.model
        f_jac = model.jac_x(x, u)
        s_inv = _tri_inv(s)
        info = self.information(camera_in_view)
        sf = s_inv @ f_jac
        n = sf @ s
        y = s_inv @ self.process_noise @ s_inv.T
        st_c = s.T @ info
        m = n + n.T - st_c @ s + y
        g_op = (_G_OF_S @ s.ravel()).reshape(N_LAM, N_X * N_X)  # (10, 16)
        # d/d lambda
        k = (sf - st_c).take(_AT_IR) * _K_SAME_COL  # vec(dN - X - Z) along each dS = E_rc, (16, 10)
        k -= (n.T + y).take(_AT_JC) * s_inv.take(_AT_IR)
        g_s = g_op @ k
        g_s += _SAME_ROW * (m * PHI_LOWER).take(_PHI_M_AT)
        # d/dx and d/du through F: vec(D) = kron(S^T, S^-1) vec(dF) for the six dF (16, 6), of
        # which only the entries that vary are non-zero
        kron_f = s.take(_F_S) * s_inv.take(_F_S_INV)  # (16, 8)
        dg_xu = g_op @ (kron_f @ model.jac_x_derivative_entries(x, u))  # (10, 6)
        return dg_xu[:, :N_X], g_s, dg_xu[:, N_X:]

    def linear_model(
        self,
        x: np.ndarray,
        s: np.ndarray,
        u: np.ndarray,
        camera_in_view: bool,
        rho_min_m: float,
        v_min_m_s: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """A (14, 14) and B (14, 2) of eq. 31 at the estimate.

        x rows: ``model.sdc`` at rho >= rho_min_m, V >= v_min_m_s (f doesn't depend on lambda).
        lambda rows: :meth:`g_jacobians` at the same clamped state and input u. Not shifted: the
        caller applies ``A - care_shift * I`` (docs/paper.md, pitfall 3).
        """
        x_lin = np.array([max(x[0], rho_min_m), x[1], x[2], max(x[3], v_min_m_s)])
        a_x, b_x = self.model.sdc(x_lin, rho_min_m, v_min_m_s)
        dg_dx, dg_dlam, dg_du = self.g_jacobians(x_lin, s, u, camera_in_view)
        a = np.zeros((N_XI, N_XI))
        b = np.empty((N_XI, N_U))
        a[:N_X, :N_X] = a_x
        a[N_X:, :N_X] = dg_dx
        a[N_X:, N_X:] = dg_dlam
        b[:N_X] = b_x
        b[N_X:] = dg_du
        return a, b


def _tri_inv(s: np.ndarray) -> np.ndarray:
    """S^-1 of a lower-triangular S (4, 4) with non-zero diagonal (LAPACK dtrtri)."""
    s_inv, info = lapack.dtrtri(s, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"S is singular (dtrtri info {info}): a diagonal entry is zero")
    return np.asarray(s_inv)
