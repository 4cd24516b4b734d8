"""TVLQR against scipy's DARE at long horizons."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from trajopt.tvlqr import tvlqr


def test_long_horizon_first_gain_is_scipys_dare_gain(riccati) -> None:
    T = 300
    p, _, _, K, _ = riccati(T, np.zeros(2))
    A, B, Q, R = p.A, p.B, p.Q, p.R
    Pinf = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K_dare = -np.linalg.solve(R + B.T @ Pinf @ B, B.T @ Pinf @ A)
    np.testing.assert_allclose(K[0], K_dare, rtol=1e-8)
    # TVLQR on the same linear system is the same recursion.
    Kt, _ = tvlqr(np.repeat(A[None], T, 0), np.repeat(B[None], T, 0), Q, R, p.Q_T)
    np.testing.assert_allclose(Kt, K, rtol=1e-10)
