"""Gaussian-process dynamics models for PILCO: one GP per output dimension (own torch code, no
gpytorch: the moment matching needs the kernel's pieces, which gpytorch hides).

`SEGP`: zero prior mean, SE-ARD kernel k_a(x, x') = sf_a^2 exp(-(x - x')' L_a^-1 (x - x') / 2)
plus Gaussian noise sn_a^2, hyper-parameters (log ell, log sf, log sn per output) by maximising
the log marginal likelihood (Rasmussen & Williams 2006, eq. 2.30) with L-BFGS-B, gradients by
torch autograd. As in the PILCO toolbox (`hypCurb`), a soft barrier keeps each length-scale
below `max_ell` times its input's spread and the signal-to-noise ratio below `max_snr`, which
the few points of a first trial otherwise let the optimiser leave.

`LinearGP`: the same interface with a linear kernel k(x, x') = x~' P x~' (x~ = (x, 1)), i.e.
Bayesian linear regression with prior w ~ N(0, P) per output; its predictive mean is linear and
its moments at Gaussian inputs are exact closed forms, which makes it the reference against
which the PILCO propagation is tested (`tests/policysearch/modelbased`).

Shapes: inputs X (N, D), targets Y (N, E).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.optimize
import torch
from torch import Tensor

from policysearch.modelbased.moments import se_gram, se_moments

DTYPE = torch.float64


def _check_data(X: np.ndarray, Y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if X.ndim != 2 or Y.ndim != 2 or len(X) != len(Y):
        raise ValueError(f"GP data must be X (N, D) and Y (N, E) with the same N; got {X.shape}, {Y.shape}")
    if len(X) < 2:
        raise ValueError(f"a GP needs at least 2 points, got {len(X)}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError("GP data has non-finite entries")
    return X, Y


@dataclass(frozen=True)
class SEGP:
    """A trained multi-output SE-ARD GP. Shapes: X (N, D), Y (N, E), log_ell (E, D), log_sf, log_sn (E,)."""

    X: Tensor
    Y: Tensor
    log_ell: Tensor
    log_sf: Tensor
    log_sn: Tensor

    @property
    def ell(self) -> Tensor:
        return torch.exp(self.log_ell)

    @property
    def sf2(self) -> Tensor:
        return torch.exp(2 * self.log_sf)

    def kernel(self, A: Tensor, B: Tensor) -> Tensor:
        """k_a(A_i, B_j) for every output a, (E, len(A), len(B))."""
        return se_gram(A, B, self.ell, self.sf2)

    def _factors(self) -> tuple[Tensor, Tensor, Tensor]:
        cached = self.__dict__.get("_cache")
        if cached is None:
            N = len(self.X)
            K = self.kernel(self.X, self.X) + torch.exp(2 * self.log_sn).view(-1, 1, 1) * torch.eye(N, dtype=DTYPE)
            L = torch.linalg.cholesky(K)
            iK = torch.cholesky_inverse(L)
            beta = torch.cholesky_solve(self.Y.T.unsqueeze(2), L).squeeze(2).T
            cached = (L, iK, beta)
            object.__setattr__(self, "_cache", cached)
        return cached

    def factor(self) -> tuple[Tensor, Tensor]:
        """(iK (E, N, N) = (K + sn^2 I)^-1, beta (N, E) = iK Y), computed once per model."""
        _, iK, beta = self._factors()
        return iK, beta

    def predict(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """Posterior mean (n, E) and variance of the latent function (n, E) at points x (n, D). The
        variance is sf^2 - |L^-1 k|^2 (a sum of squares, not k' iK k, whose terms cancel)."""
        L, _, beta = self._factors()
        k = self.kernel(x, self.X)  # (E, n, N)
        mean = torch.einsum("enN,Ne->ne", k, beta)
        v = torch.linalg.solve_triangular(L, k.transpose(1, 2), upper=False)  # (E, N, n)
        var = self.sf2.unsqueeze(0) - (v**2).sum(1).T
        return mean, var.clamp_min(0.0)

    def moments(self, m: Tensor, S: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Moment-matched prediction at x ~ N(m, S): mean (E,), covariance (E, E) and V (D, E)
        with cov[x, f(x)] = S V, the model's own uncertainty included."""
        L, iK, beta = self._factors()
        return se_moments(self.X, beta, self.ell, self.sf2, m, S, iK, L)


def neg_log_marginal_likelihood(X: Tensor, y: Tensor, log_ell: Tensor, log_sf: Tensor, log_sn: Tensor) -> Tensor:
    """-log p(y | X) of one output under the SE-ARD kernel with noise (Rasmussen & Williams eq. 2.30)."""
    Xs = X / torch.exp(log_ell)
    d2 = (Xs**2).sum(1).unsqueeze(1) + (Xs**2).sum(1).unsqueeze(0) - 2 * Xs @ Xs.T
    N = len(X)
    K = torch.exp(2 * log_sf) * torch.exp(-0.5 * d2.clamp_min(0.0)) + torch.exp(2 * log_sn) * torch.eye(N, dtype=DTYPE)
    L = torch.linalg.cholesky(K)
    alpha = torch.cholesky_solve(y.unsqueeze(1), L).squeeze(1)
    return 0.5 * y @ alpha + torch.log(torch.diagonal(L)).sum() + 0.5 * N * np.log(2 * np.pi)


def fit_segp(X: np.ndarray, Y: np.ndarray, *, max_iters: int = 300, max_ell: float = 100.0,
             max_snr: float = 500.0, min_noise: float = 1e-4) -> SEGP:
    """Fit one SE-ARD GP per column of Y by marginal likelihood (module docstring).

    The start: each length-scale the spread of its input, sf the spread of the target, sn a tenth
    of it. `min_noise` bounds sn from below (a jitter for the Cholesky factor)."""
    X, Y = _check_data(X, Y)
    D = X.shape[1]
    Xt = torch.tensor(X, dtype=DTYPE)
    x_std = np.maximum(X.std(0), 1e-6)
    lo_ell = np.log(x_std)
    out = []
    for e in range(Y.shape[1]):
        y = torch.tensor(Y[:, e], dtype=DTYPE)
        y_std = max(float(Y[:, e].std()), 1e-6)
        theta0 = np.concatenate([lo_ell, [np.log(y_std), np.log(y_std / 10)]])
        lower = [None] * D + [None, np.log(min_noise)]

        def objective(theta: np.ndarray, y: Tensor = y, y_std: float = y_std) -> tuple[float, np.ndarray]:
            th = torch.tensor(theta, dtype=DTYPE, requires_grad=True)
            log_ell, log_sf, log_sn = th[:D], th[D], th[D + 1]
            try:
                nlml = neg_log_marginal_likelihood(Xt, y, log_ell, log_sf, log_sn)
            except torch.linalg.LinAlgError:
                # a trial point of the line search far past the curb (signal-to-noise ratios of
                # ~1e6 on nearly noise-free data) leaves K numerically indefinite: report it as
                # very bad, so the line search steps back, instead of failing the fit
                return 1e30, np.zeros_like(theta)
            # the toolbox's curb: (log ratio / log limit)^30 is ~0 inside the limit, steep outside
            curb = (((log_ell - torch.tensor(lo_ell, dtype=DTYPE)) / np.log(max_ell)) ** 30).sum()
            curb = curb + ((log_sf - log_sn) / np.log(max_snr)) ** 30
            loss = nlml + curb
            loss.backward()
            assert th.grad is not None
            return float(loss.detach()), th.grad.numpy().astype(np.float64)

        res = scipy.optimize.minimize(objective, theta0, jac=True, method="L-BFGS-B",
                                      bounds=list(zip(lower, [None] * (D + 2), strict=True)),
                                      options={"maxiter": max_iters})
        out.append(res.x)
    H = np.array(out)
    return SEGP(Xt, torch.tensor(Y, dtype=DTYPE), torch.tensor(H[:, :D], dtype=DTYPE),
                torch.tensor(H[:, D], dtype=DTYPE), torch.tensor(H[:, D + 1], dtype=DTYPE))


@dataclass(frozen=True)
class LinearGP:
    """Bayesian linear regression per output, y_a = w_a' (x, 1) + eps, w_a ~ N(0, prior_var I),
    eps ~ N(0, noise_var): the GP with a linear kernel. Shapes: w_mean (E, D + 1), w_cov (E, D + 1, D + 1)."""

    w_mean: Tensor
    w_cov: Tensor

    def predict(self, x: Tensor) -> tuple[Tensor, Tensor]:
        xt = torch.cat([x, torch.ones(len(x), 1, dtype=DTYPE)], 1)
        return xt @ self.w_mean.T, torch.einsum("ni,aij,nj->na", xt, self.w_cov, xt)

    def moments(self, m: Tensor, S: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Exact: E[y] = w~' m~, cov[y_a, y_b] = w_a' S w_b + delta_ab (tr(C_a S~) + m~' C_a m~),
        cov[x, y] = S W' (so V = W'), with m~ = (m, 1), S~ = S padded with zeros."""
        D = len(m)
        mt = torch.cat([m, torch.ones(1, dtype=DTYPE)])
        St = torch.zeros(D + 1, D + 1, dtype=DTYPE)
        St[:D, :D] = S
        W = self.w_mean[:, :D]
        var = torch.einsum("aij,ij->a", self.w_cov, St) + torch.einsum("i,aij,j->a", mt, self.w_cov, mt)
        C = W @ S @ W.T + torch.diag(var)
        return self.w_mean @ mt, 0.5 * (C + C.T), W.T


def fit_linear_gp(X: np.ndarray, Y: np.ndarray, *, prior_var: float = 100.0, noise_var: float = 1e-4) -> LinearGP:
    """The posterior over each output's weights (fixed prior and noise variances)."""
    X, Y = _check_data(X, Y)
    Xt = np.hstack([X, np.ones((len(X), 1))])
    A = Xt.T @ Xt / noise_var + np.eye(Xt.shape[1]) / prior_var
    cov = np.linalg.inv(A)
    mean = (cov @ Xt.T @ Y / noise_var).T
    E = Y.shape[1]
    return LinearGP(torch.tensor(mean, dtype=DTYPE), torch.tensor(np.repeat(cov[None], E, 0), dtype=DTYPE))
