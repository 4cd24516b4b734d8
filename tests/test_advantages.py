from __future__ import annotations

import numpy as np
import pytest

from policysearch.advantages import discounted_returns, reward_to_go


def test_discounted_returns_geometric() -> None:
    g = discounted_returns(np.ones(50), gamma=0.9)
    np.testing.assert_allclose(g[0], (1 - 0.9**50) / (1 - 0.9))
    np.testing.assert_allclose(g[-1], 1.0)


def test_discounted_returns_hand_table_with_bootstrap() -> None:
    # r = [1, 2, 3], gamma = 0.5, V(x_T) = 8:
    # G_2 = 3 + 0.5*8 = 7, G_1 = 2 + 0.5*7 = 5.5, G_0 = 1 + 0.5*5.5 = 3.75
    g = discounted_returns(np.array([1.0, 2.0, 3.0]), 0.5, bootstrap=8.0)
    np.testing.assert_allclose(g, [3.75, 5.5, 7.0])


def test_batched_and_reward_to_go() -> None:
    r = np.arange(12.0).reshape(3, 4)
    g = reward_to_go(r)
    np.testing.assert_allclose(g, np.cumsum(r[:, ::-1], axis=1)[:, ::-1])
    gb = discounted_returns(r, 0.9, bootstrap=np.array([1.0, 2.0, 3.0]))
    for i in range(3):
        np.testing.assert_allclose(gb[i], discounted_returns(r[i], 0.9, bootstrap=float(i + 1)))


def test_bad_gamma() -> None:
    with pytest.raises(ValueError, match="gamma must be in"):
        discounted_returns(np.ones(3), 1.5)
