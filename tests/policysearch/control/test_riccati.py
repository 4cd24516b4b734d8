"""The control-limited Riccati kernel and its box QP against hand-solved cases, optimality
conditions and independent solutions."""

from __future__ import annotations

import numpy as np

from policysearch.control import box_qp


def test_box_qp_matches_a_hand_solved_case() -> None:
    """min 1/2 x'x + g'x, g = (-2, 0.5), box [-1, 1]^2: x = clip(-g) = (1, -0.5); x_0 clamped."""
    x, free, L = box_qp(np.eye(2), np.array([-2.0, 0.5]), -np.ones(2), np.ones(2), np.zeros(2))
    np.testing.assert_allclose(x, [1.0, -0.5])
    assert free.tolist() == [False, True] and L is not None


def test_box_qp_meets_its_optimality_conditions_on_random_problems() -> None:
    """KKT of min 1/2 x'Hx + g'x on a box, H positive definite: x inside the box, the gradient zero
    on the free controls, pushing outwards on the clamped ones; the factor is H's on the free set."""
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(1, 8))
        M = rng.normal(size=(n, n))
        H = M @ M.T + 1e-2 * np.eye(n)
        g = 5 * rng.normal(size=n)
        lo, hi = -rng.uniform(0.1, 2, n), rng.uniform(0.1, 2, n)
        x, free, L = box_qp(H, g, lo, hi, np.zeros(n))
        grad = g + H @ x
        assert np.all(x >= lo) and np.all(x <= hi)
        np.testing.assert_allclose(grad[free], 0.0, atol=1e-8)
        assert np.all(((x[~free] <= lo[~free]) & (grad[~free] > 0)) | ((x[~free] >= hi[~free]) & (grad[~free] < 0)))
        if free.any():
            assert L is not None
            np.testing.assert_allclose(L @ L.T, H[np.ix_(free, free)], rtol=1e-10, atol=1e-10)


def test_the_kernels_are_compiled_once_whatever_arrays_they_are_given() -> None:
    """Read-only inputs (frozen fields, broadcast bounds) and the pass's own QP calls reach the
    compiled kernels as one array type, so a fresh checkout compiles each kernel once."""
    from policysearch.control import riccati
    from policysearch.control.riccati import compiled_signatures

    rng = np.random.default_rng(0)
    T, nx, nu = 4, 3, 2
    A, B = rng.normal(size=(T, nx, nx)) * 0.3, rng.normal(size=(T, nx, nu))
    Hxx, Huu, HT = np.eye(nx), np.eye(nu), np.eye(nx)
    for a in (A, B, Hxx, Huu, HT):
        a.setflags(write=False)
    bounded = riccati(A, B, Hxx, Huu, HT, gx=np.ones(nx), lower=np.broadcast_to(-0.1, (nu,)), upper=np.full(nu, 0.1))
    free = riccati(A.copy(), B.copy(), Hxx.copy(), Huu.copy(), HT.copy(), gx=np.ones(nx))
    assert bounded.ok and free.ok and np.all(np.abs(bounded.k) <= 0.1 + 1e-12)
    lo = np.broadcast_to(-1.0, (nu,))
    x, _, _ = box_qp(np.eye(nu), np.ones(nu), lo, np.ones(nu), np.zeros(nu))
    np.testing.assert_allclose(x, -np.ones(nu))
    # the two entry points once each; the kernels only they call at most once (none when the pass
    # comes from numba's cache, which holds them inside it)
    counts = compiled_signatures()
    assert counts["_pass"] == counts["_box_qp"] == 1 and max(counts.values()) == 1, counts
