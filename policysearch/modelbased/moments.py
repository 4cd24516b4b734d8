"""Exact first and second moments of the maps PILCO chains at Gaussian inputs (torch, so every
moment is differentiable by autograd).

Deisenroth & Rasmussen 2011 (ICML), section 2.2, and Deisenroth's thesis (2010), section 2.3:
for x ~ N(m, S) and a map y = f(x), each function returns E[y], cov[y] and the input-output
covariance cov[x, y], the last in PILCO's form cov[x, y] = S V so that any z jointly Gaussian
with x gets cov[z, y] = cov[z, x] V (exact when (z, x) is jointly Gaussian: the cross term is
linear in the input's deviations). `append` adds y to a running joint Gaussian this way.

- `se_moments`: y_a = sum_i beta_ai k_a(x, X_i), the posterior mean of a GP with an SE-ARD
  kernel k_a(x, x') = sf_a^2 exp(-(x - x')' L_a^-1 (x - x') / 2) (thesis eqs. 2.34-2.55); with
  `iK` the GP's own predictive variance is added (E[var f] = sf^2 - tr(iK Q)), without it the
  map is the deterministic RBF network PILCO uses as a policy. Moments:

      q_ai   = sf_a^2 |S L_a^-1 + I|^(-1/2) exp(-nu_i' (S + L_a)^-1 nu_i / 2),   nu_i = X_i - m
      E[y_a] = beta_a' q_a,        V_a = (S + L_a)^-1 sum_i beta_ai q_ai nu_i
      Q_ab,ij = k_a(X_i, m) k_b(X_j, m) |R|^(-1/2) exp(z' R^-1 S z / 2),
               R = S (L_a^-1 + L_b^-1) + I,   z = L_a^-1 nu_i + L_b^-1 nu_j
      E[y_a y_b] = beta_a' Q_ab beta_b  (+ delta_ab (sf_a^2 - tr(iK_a Q_aa)) with iK)

- `sin_moments`: y = (sin b, cos b) for b = T x jointly Gaussian (angles, and the sine
  saturation's arguments): E[sin b] = exp(-s/2) sin mu, the products by sin a sin c =
  (cos(a - c) - cos(a + c)) / 2, and cov[x, sin b] = cov[x, b] E[cos b] (Stein's lemma).
- `linear_moments`: y = W x + c.
- `saturating_cost`: E[1 - exp(-(p - p*)' (p - p*) / (2 sigma_c^2))] for p = P x + p0 Gaussian:
  1 - |I + S_p W|^(-1/2) exp(-(mu_p - p*)' W (I + S_p W)^-1 (mu_p - p*) / 2), W = I / sigma_c^2.
"""

from __future__ import annotations

import torch
from torch import Tensor


def _sym(S: Tensor) -> Tensor:
    return 0.5 * (S + S.transpose(-1, -2))


def se_gram(A: Tensor, B: Tensor, ell: Tensor, sf2: Tensor) -> Tensor:
    """k(A_i, B_j) = sf2 exp(-|(A_i - B_j) / ell|^2 / 2), batched over leading dims of ell (..., D)
    and sf2 (...); returns (..., len(A), len(B))."""
    As = A / ell.unsqueeze(-2)
    Bs = B / ell.unsqueeze(-2)
    d2 = (As**2).sum(-1).unsqueeze(-1) + (Bs**2).sum(-1).unsqueeze(-2) - 2 * As @ Bs.transpose(-1, -2)
    return sf2.unsqueeze(-1).unsqueeze(-1) * torch.exp(-0.5 * d2.clamp_min(0.0))


def se_moments(X: Tensor, beta: Tensor, ell: Tensor, sf2: Tensor, m: Tensor, S: Tensor,
               iK: Tensor | None = None, chol: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Moments of y_a = sum_i beta_ai k_a(x, X_i) at x ~ N(m, S) (module docstring).

    Shapes: X (N, D), beta (N, E), ell (E, D) length-scales, sf2 (E,) signal variances,
    m (D,), S (D, D); for the GP's own variance iK (E, N, N) = (K + sn^2 I)^-1 and chol (E, N, N)
    its lower Cholesky factors L (K + sn^2 I = L L'), else both None. Returns M (E,), C (E, E),
    V (D, E)."""
    E, D = ell.shape
    nu = X - m  # (N, D)
    iL = 1.0 / ell**2  # (E, D)
    eye = torch.eye(D, dtype=X.dtype)
    # mean and input-output covariance
    B = S.unsqueeze(0) + torch.diag_embed(ell**2)  # (E, D, D)
    t = torch.linalg.solve(B, nu.T.unsqueeze(0).expand(E, D, -1))  # (E, D, N): B_a^-1 nu_i
    quad = (nu.T.unsqueeze(0) * t).sum(1)  # (E, N)
    logdetR = torch.linalg.slogdet(S.unsqueeze(0) * iL.unsqueeze(1) + eye)[1]  # |S L^-1 + I|
    q = sf2.unsqueeze(1) * torch.exp(-0.5 * quad - 0.5 * logdetR.unsqueeze(1))  # (E, N)
    bq = beta.T * q  # (E, N)
    M = bq.sum(1)
    V = (t @ bq.unsqueeze(2)).squeeze(2).T  # (D, E)
    # second moments over the pairs a <= b only (Q_ba is Q_ab transposed): E (E + 1) / 2 of E^2
    ia, ib = torch.triu_indices(E, E)
    a = nu.unsqueeze(0) * iL.unsqueeze(1)  # (E, N, D): L_a^-1 nu_i
    logk = torch.log(sf2).unsqueeze(1) - 0.5 * (nu.unsqueeze(0) * a).sum(2)  # (E, N)
    R = S @ torch.diag_embed(iL[ia] + iL[ib]) + eye  # (P, D, D)
    A = _sym(torch.linalg.solve(R, S.expand(len(ia), D, D)))  # R^-1 S
    aA = torch.einsum("pnd,pde->pne", a[ia], A)  # (P, N, D): (L_a^-1 nu_i)' R_ab^-1 S
    zz_aa = (aA * a[ia]).sum(2)  # (P, N)
    zz_bb = (torch.einsum("pnd,pde->pne", a[ib], A) * a[ib]).sum(2)  # (P, N)
    cross = aA @ a[ib].transpose(1, 2)  # (P, N, N)
    # Q_ab = |R|^-1/2 (k_a k_b' o exp(delta)) with delta -> 0 as S -> 0. The covariance is a small
    # difference of large sums (beta and iK have entries ~cond(K) of either sign), so it is taken
    # from Q - |R|^-1/2 k_a k_b' = |R|^-1/2 k_a k_b' o expm1(delta), which vanishes with S, and
    # the point values (dQ = that difference): E[y_a y_b] - M_a M_b = |R|^-1/2 (mu_a mu_b +
    # beta_a' dQ_ab beta_b) - M_a M_b,
    # mu = beta' k the posterior mean at m; the model's variance sf^2 - tr(iK Q_aa) as
    # (sf^2 - |L^-1 k_a|^2) + (1 - |R|^-1/2) |L^-1 k_a|^2 - |R|^-1/2 tr(iK dQ_aa), whose first
    # term is the GP's variance at m through its Cholesky factor L.
    delta = 0.5 * (zz_aa.unsqueeze(2) + zz_bb.unsqueeze(1) + 2 * cross)
    logkk = logk[ia].unsqueeze(2) + logk[ib].unsqueeze(1)
    kk = torch.exp(logkk)
    small = delta.abs() < 1.0  # expm1 where it is exact; elsewhere the difference does not cancel
    dQ = torch.where(small, kk * torch.expm1(torch.where(small, delta, 0.0)), torch.exp(logkk + delta) - kk)
    half_logdetR = 0.5 * torch.linalg.slogdet(R)[1]
    sR = torch.exp(-half_logdetR)  # |R|^-1/2
    k = torch.exp(logk)  # (E, N): k_a(X_i, m)
    mu = (beta.T * k).sum(1)
    c_pairs = sR * (mu[ia] * mu[ib] + torch.einsum("pn,pnm,pm->p", beta.T[ia], dQ, beta.T[ib])) - M[ia] * M[ib]
    if iK is not None:  # the model's own variance on the pairs (a, a), which come in the order a = 0 .. E-1
        if chol is None:
            raise ValueError("se_moments: the model's variance needs the Cholesky factors `chol` with `iK`")
        d = torch.nonzero(ia == ib).squeeze(1)
        v2 = (torch.linalg.solve_triangular(chol, k.unsqueeze(2), upper=False) ** 2).sum((1, 2))  # |L^-1 k_a|^2
        model_var = (sf2 - v2) - torch.expm1(-half_logdetR[d]) * v2 - sR[d] * (iK * dQ[d]).sum((1, 2))
        c_pairs = c_pairs.index_add(0, d, model_var)
    C = _sym(torch.zeros(E, E, dtype=X.dtype).index_put((ia, ib), c_pairs).index_put((ib, ia), c_pairs))
    return M, C, V


def linear_moments(W: Tensor, c: Tensor, m: Tensor, S: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """y = W x + c at x ~ N(m, S). Shapes: W (E, D), c (E,). Returns M (E,), C (E, E), V (D, E)."""
    return W @ m + c, _sym(W @ S @ W.T), W.T


def sin_moments(T: Tensor, m: Tensor, S: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Exact moments of y = (sin b, cos b), b = T x, x ~ N(m, S).

    Shapes: T (k, D). Returns M (2k,), C (2k, 2k), X (D, 2k) = cov[x, y] (the covariance itself,
    not PILCO's V: S may be singular)."""
    mu, Sb = T @ m, _sym(T @ S @ T.T)
    s = torch.diagonal(Sb)
    e = torch.exp(-0.5 * s)
    Esin, Ecos = e * torch.sin(mu), e * torch.cos(mu)
    ssum = s.unsqueeze(1) + s.unsqueeze(0)
    em = torch.exp(-0.5 * (ssum - 2 * Sb))  # E-factor of b_i - b_j
    ep = torch.exp(-0.5 * (ssum + 2 * Sb))  # of b_i + b_j
    dm, dp = mu.unsqueeze(1) - mu.unsqueeze(0), mu.unsqueeze(1) + mu.unsqueeze(0)
    ss = 0.5 * (em * torch.cos(dm) - ep * torch.cos(dp)) - torch.outer(Esin, Esin)
    cc = 0.5 * (em * torch.cos(dm) + ep * torch.cos(dp)) - torch.outer(Ecos, Ecos)
    sc = 0.5 * (ep * torch.sin(dp) + em * torch.sin(dm)) - torch.outer(Esin, Ecos)
    C = _sym(torch.cat([torch.cat([ss, sc], 1), torch.cat([sc.T, cc], 1)], 0))
    cxb = S @ T.T  # (D, k)
    X = torch.cat([cxb * Ecos, -cxb * Esin], 1)
    return torch.cat([Esin, Ecos]), C, X


def append(m: Tensor, S: Tensor, my: Tensor, Sy: Tensor, Sxy: Tensor) -> tuple[Tensor, Tensor]:
    """The joint Gaussian of (x, y) from x ~ N(m, S), y's moments and cov[x, y] = Sxy (D, E)."""
    top = torch.cat([S, Sxy], 1)
    bottom = torch.cat([Sxy.T, Sy], 1)
    return torch.cat([m, my]), _sym(torch.cat([top, bottom], 0))


def saturating_cost(P: Tensor, p0: Tensor, target: Tensor, width: float, m: Tensor, S: Tensor) -> Tensor:
    """E[1 - exp(-|p - target|^2 / (2 width^2))] for p = P x + p0, x ~ N(m, S). Shapes: P (k, D)."""
    mp, Sp = P @ m + p0, _sym(P @ S @ P.T)
    k = len(mp)
    Wm = torch.eye(k, dtype=m.dtype) / width**2
    IpSW = torch.eye(k, dtype=m.dtype) + Sp @ Wm
    d = mp - target
    quad = d @ Wm @ torch.linalg.solve(IpSW, d)
    return 1.0 - torch.exp(-0.5 * quad - 0.5 * torch.linalg.slogdet(IpSW)[1])
