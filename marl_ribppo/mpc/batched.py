"""A batched solver of the ego's MPC: one interior-point method for B programs at once.

Every `LongitudinalMPC` solves the same quadratic program with different parameter values
(`marl_ribppo.mpc.fast`: OSQP's ``P`` and ``A`` are fixed, and ``q``, ``l``, ``u`` are
affine in the stacked parameter vector ``p``). `BatchedQP` takes that compiled program once
and solves it for B parameter vectors in one vectorised call, which is what a batch of
scenes (`marl_ribppo.env.vector.BatchedVectorEnv`) needs: one solve for all of them instead
of B calls into OSQP.

Condensing
----------
The equality rows ``A_eq x = b(p)`` (the double-integrator dynamics and the initial state)
are eliminated once: ``x = x0(p) + Z w`` with ``x0(p)`` the least-norm solution (affine in
``p``) and ``Z`` an orthonormal basis of the null space of ``A_eq``. What is left is a
small dense program in ``w`` (one coordinate per acceleration and per gap slack)::

    minimise  1/2 w' H w + c(p)' w     subject to  G w <= h(p)

with ``H = Z' P Z``, ``c(p) = Z' (P x0(p) + q(p))``, ``G = F Z`` and
``h(p) = g(p) - F x0(p)`` (``F x <= g`` the inequality rows), all affine maps fixed at
construction.

The method
----------
Mehrotra's predictor-corrector primal-dual interior-point method (as in Nocedal and Wright,
Numerical Optimization, Algorithm 16.4) with slacks ``s = h - G w >= 0`` and multipliers
``lambda >= 0``: each iteration solves the reduced Newton system
``(H + G' diag(lambda / s) G) dw = rhs`` once for the affine-scaling (predictor) step and
once for the centred (corrector) step, and moves by 0.99 of the largest step that keeps
``s`` and ``lambda`` positive. A program stops when its scaled residuals and its mean
complementarity are below `TOLERANCE`; the others go on. Every operation is done per
program (a stack of small matrices, each multiplied and solved on its own), so a program's
iterates do not depend on the other programs of the batch: solving it alone gives the same
floats. A program that has not converged after `MAX_ITERATIONS` is reported as such
(status ``"max_iterations"``), and its caller falls back as it does on an OSQP failure.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from marl_ribppo.mpc.fast import DirectQP
from marl_ribppo.mpc.params import COST_SCALE

FloatArray = NDArray[np.float64]

TOLERANCE = 1e-7
"""Convergence threshold on the scaled primal and dual residuals and the mean
complementarity ``s' lambda / m`` (the Newton systems get too ill-conditioned for much
tighter residuals in float64)."""
MAX_ITERATIONS = 40
"""Iterations after which an unconverged program is given up."""
STEP_FRACTION = 0.99
"""Fraction of the largest positivity-preserving step taken."""


class BatchedQP:
    """The MPC's quadratic program, condensed, solved for many parameter vectors at once."""

    def __init__(self, direct: DirectQP) -> None:
        n, n_eq = direct.n, direct.n_eq
        p_matrix = direct.P.toarray()
        p_matrix = np.triu(p_matrix) + np.triu(p_matrix, 1).T  # OSQP keeps the upper triangle
        a_matrix = direct.A.toarray()
        a_eq, f = a_matrix[:n_eq], a_matrix[n_eq:]
        base, m_map = direct.base, direct.M
        # Affine maps of the stacked parameters p: q = q0 + Q p, b = b0 + Bm p, g = g0 + Gm p.
        q0, q1 = base[:n], m_map[:n]
        b0, b1 = base[n : n + n_eq], m_map[n : n + n_eq]
        g0, g1 = base[n + n_eq :], m_map[n + n_eq :]
        u, sing, vt = np.linalg.svd(a_eq)
        rank = int(np.sum(sing > sing.max() * 1e-10))
        pinv = (vt[:rank].T / sing[:rank]) @ u[:, :rank].T  # least-norm solution map
        z = vt[rank:].T  # (n, n - rank), orthonormal null space of A_eq
        x0_0, x0_1 = pinv @ b0, pinv @ b1
        self.z = z
        self.x0 = (x0_0, x0_1)
        # The objective is divided by cvxpy's (positive) cost scale: the same minimiser,
        # with multipliers of order one, so that one absolute tolerance fits them all.
        scale = 1.0 / COST_SCALE
        self.hessian = scale * (z.T @ p_matrix @ z)
        self.c = (scale * (z.T @ (p_matrix @ x0_0 + q0)), scale * (z.T @ (p_matrix @ x0_1 + q1)))
        self.g = f @ z
        self.h = (g0 - f @ x0_0, g1 - f @ x0_1)
        self.accel_index = direct.accel_index
        self.speed_index = direct.speed_index
        self.n_w = z.shape[1]
        self.m = f.shape[0]
        self._gt = np.ascontiguousarray(self.g.T)

    def _affine(self, pair: tuple[FloatArray, FloatArray], p: FloatArray) -> FloatArray:
        """``pair[0] + pair[1] p`` for each row of ``p`` (B, n_p): (B, k), row by row."""
        out: FloatArray = pair[0] + (pair[1] @ p[:, :, None])[:, :, 0]
        return out

    def _system(self, d: FloatArray) -> FloatArray:
        """``H + G' diag(d) G`` per program, d (B, m): (B, n_w, n_w)."""
        scaled = self._gt[None, :, :] * d[:, None, :]  # (B, n_w, m)
        out: FloatArray = self.hessian[None] + scaled @ self.g  # one product per program
        return out

    @staticmethod
    def _solve(k: FloatArray, rhs: FloatArray) -> FloatArray:
        """``k^{-1} rhs`` per program; NaN rows for a program whose system is singular."""
        try:
            solved = np.linalg.solve(k, rhs[:, :, None])[:, :, 0]
            out: FloatArray = np.asarray(solved, dtype=np.float64)
        except np.linalg.LinAlgError:  # a singular system: solve one by one
            out = np.full(rhs.shape, np.nan)
            for i in range(k.shape[0]):
                try:
                    out[i] = np.linalg.solve(k[i], rhs[i])
                except np.linalg.LinAlgError:
                    pass  # NaN: the caller gives this program up, unconverged
        return out

    def _step(
        self, s: FloatArray, lam: FloatArray, r_d: FloatArray, r_p: FloatArray, mu: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """One predictor-corrector step of the programs given (their rows only)."""
        d = lam / s
        k = self._system(d)  # the same system for both steps

        def newton(r_c: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
            dw = self._solve(k, -r_d - self._gtv(r_c / s + d * r_p))
            ds = -r_p - self._gw(dw)
            return dw, ds, (r_c - lam * ds) / s

        # predictor (affine scaling): complementarity target 0
        dw, ds, dl = newton(-lam * s)
        alpha = np.minimum(np.minimum(_max_step(s, ds), _max_step(lam, dl)), 1.0)
        mu_aff = ((s + alpha[:, None] * ds) * (lam + alpha[:, None] * dl)).sum(axis=1) / self.m
        sigma = (mu_aff / mu) ** 3
        # corrector: centred, with the second-order term of the predictor
        dw, ds, dl = newton(-lam * s - ds * dl + (sigma * mu)[:, None])
        alpha = np.minimum(STEP_FRACTION * np.minimum(_max_step(s, ds), _max_step(lam, dl)), 1.0)
        step = alpha[:, None]
        return step * dw, step * ds, step * dl

    def _gw(self, w: FloatArray) -> FloatArray:
        out: FloatArray = (self.g[None] @ w[:, :, None])[:, :, 0]
        return out

    def _gtv(self, v: FloatArray) -> FloatArray:
        out: FloatArray = (self._gt[None] @ v[:, :, None])[:, :, 0]
        return out

    def solve(
        self, p: FloatArray
    ) -> tuple[NDArray[np.bool_], FloatArray, FloatArray, NDArray[np.int64]]:
        """Solve for every row of ``p`` (B, n_p): (converged (B,), accelerations (B, H),
        speeds (B, H + 1), iterations (B,))."""
        p = np.atleast_2d(np.asarray(p, dtype=np.float64))
        b = p.shape[0]
        c = self._affine(self.c, p)
        h = self._affine(self.h, p)
        hw = self.hessian[None]
        w = np.zeros((b, self.n_w))
        s = np.maximum(h, 1.0)
        lam = np.ones((b, self.m))
        scale_d = 1.0 + np.abs(c).max(axis=1)
        active = np.ones(b, dtype=bool)
        failed = np.zeros(b, dtype=bool)
        iterations = np.zeros(b, dtype=np.int64)
        for _ in range(MAX_ITERATIONS):
            r_d = (hw @ w[:, :, None])[:, :, 0] + c + self._gtv(lam)
            r_p = self._gw(w) + s - h
            mu = (s * lam).sum(axis=1) / self.m
            done = (
                (np.abs(r_d).max(axis=1) <= TOLERANCE * scale_d)
                & (np.abs(r_p).max(axis=1) <= TOLERANCE)
                & (mu <= TOLERANCE)
            )
            active &= ~done
            rows = np.flatnonzero(active)
            if rows.size == 0:
                break
            dw, ds, dl = self._step(s[rows], lam[rows], r_d[rows], r_p[rows], mu[rows])
            broken = ~(np.isfinite(dw).all(axis=1) & np.isfinite(ds).all(axis=1))
            if broken.any():  # a singular or non-finite Newton system: give the program up
                active[rows[broken]] = False
                failed[rows[broken]] = True
                keep = ~broken
                rows, dw, ds, dl = rows[keep], dw[keep], ds[keep], dl[keep]
            w[rows] += dw
            s[rows] += ds
            lam[rows] += dl
            iterations[rows] += 1
        x = self._affine(self.x0, p) + (self.z[None] @ w[:, :, None])[:, :, 0]
        return ~(active | failed), x[:, self.accel_index], x[:, self.speed_index], iterations


def _max_step(x: FloatArray, dx: FloatArray) -> FloatArray:
    """The largest ``alpha`` in (0, inf] with ``x + alpha dx >= 0`` per row (x > 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(dx < 0, -x / dx, np.inf)
    out: FloatArray = ratio.min(axis=1)
    return out
