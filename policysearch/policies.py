"""Torch policies behind one small protocol.

Every policy is a `torch.nn.Module` with

    sample(obs, generator)  -> act         draw a ~ pi(. | obs) with an explicit torch.Generator
    log_prob(obs, act)      -> (B,)        log pi(act | obs), differentiable in the parameters
    mean(obs)               -> act         the deterministic action (Gaussian mean, argmax logit)
    act(obs_np, ...)        -> np.ndarray  numpy in, numpy out, for rollouts and experts
    get_flat() / set_flat(theta)           the parameters as one vector (finite differences)

Shapes: obs (B, obs_dim) (or (B,) integer states for the tabular policy), act (B, act_dim) for
continuous policies and (B,) int64 for discrete ones. A single unbatched observation is accepted
by `act` and returned unbatched.

Observations pass through an `ObsNormalizer` (buffers, saved with the policy) before anything
else, so a policy trained on normalised inputs is used on raw ones.
"""

from __future__ import annotations

import math
import os
import pickle
from collections.abc import Callable, Sequence
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn

from policysearch.data.atomic import atomic_write

LOG_2PI = math.log(2.0 * math.pi)


class ObsNormalizer(nn.Module):
    """x -> (x - mean) / std with `mean`, `std` stored as buffers; identity until set."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, obs_dim: int, dtype: torch.dtype) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(obs_dim, dtype=dtype))
        self.register_buffer("std", torch.ones(obs_dim, dtype=dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def set(self, mean: np.ndarray, std: np.ndarray, *, min_std: float = 1e-6) -> None:
        mean = np.asarray(mean, dtype=np.float64)
        std = np.asarray(std, dtype=np.float64)
        if mean.shape != self.mean.shape or std.shape != self.std.shape:
            raise ValueError(
                f"normaliser expects mean and std of shape {tuple(self.mean.shape)}, got {mean.shape}, {std.shape}"
            )
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std))):
            raise ValueError("normaliser mean/std must be finite")
        self.mean.copy_(torch.as_tensor(mean, dtype=self.mean.dtype))
        self.std.copy_(torch.as_tensor(np.maximum(std, min_std), dtype=self.std.dtype))


def mlp(
    sizes: Sequence[int], activation: type[nn.Module] = nn.Tanh, dtype: torch.dtype = torch.float32
) -> nn.Sequential:
    """Fully connected layers sizes[0] -> ... -> sizes[-1], activation between (not after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1], dtype=dtype))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


_ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
_NUMPY_ACTIVATIONS: dict[type[nn.Module], Callable[[np.ndarray], np.ndarray]] = {
    nn.Tanh: np.tanh,
    nn.ReLU: lambda z: np.maximum(z, 0.0),
    nn.ELU: lambda z: np.where(z > 0, z, np.expm1(np.minimum(z, 0.0))),
}


def _affine(W: np.ndarray, b: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    return lambda z: z @ W + b


def numpy_mlp(net: nn.Sequential) -> Callable[[np.ndarray], np.ndarray]:
    """A float64 numpy copy of a Sequential of Linear layers and the activations above."""
    ops: list[Callable[[np.ndarray], np.ndarray]] = []
    for layer in net:
        if isinstance(layer, nn.Linear):
            W = layer.weight.detach().cpu().numpy().astype(np.float64).T.copy()
            b = layer.bias.detach().cpu().numpy().astype(np.float64)
            ops.append(_affine(W, b))
        elif type(layer) in _NUMPY_ACTIVATIONS:
            ops.append(_NUMPY_ACTIVATIONS[type(layer)])
        else:
            raise TypeError(f"no numpy version of layer {type(layer).__name__}")

    def forward(z: np.ndarray) -> np.ndarray:
        for op in ops:
            z = op(z)
        return z

    return forward


class Policy(nn.Module):
    """Base class: the protocol above. Subclasses implement `sample`, `log_prob`, `mean`."""

    discrete: ClassVar[bool] = False
    obs_dim: int
    act_dim: int

    def __init__(self, obs_dim: int, act_dim: int, dtype: torch.dtype) -> None:
        super().__init__()
        if obs_dim <= 0 or act_dim <= 0:
            raise ValueError(f"obs_dim and act_dim must be positive, got {obs_dim}, {act_dim}")
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.dtype = dtype
        self.normalizer = ObsNormalizer(self.obs_dim, dtype)

    # -- protocol --------------------------------------------------------------------------------
    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """log pi(act | obs), so `torch.func.functional_call` can differentiate the log-likelihood."""
        return self.log_prob(obs, act)

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        raise NotImplementedError

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def entropy(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def config(self) -> dict[str, Any]:
        """Constructor keyword arguments, JSON-friendly, so `load_policy` can rebuild the module."""
        raise NotImplementedError

    # -- numpy convenience -----------------------------------------------------------------------
    def obs_tensor(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        t = torch.as_tensor(obs, dtype=self.dtype)
        if t.shape[-1:] != (self.obs_dim,):
            raise ValueError(f"observation has shape {tuple(t.shape)}, expected (..., {self.obs_dim})")
        return t

    @torch.no_grad()
    def act(
        self,
        obs: np.ndarray,
        *,
        deterministic: bool = True,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """Action(s) for numpy observation(s): (obs_dim,) -> (act_dim,), (B, obs_dim) -> (B, act_dim)."""
        o = self.obs_tensor(obs)
        single = o.ndim == 1
        if single:
            o = o.unsqueeze(0)
        a = self.mean(o) if deterministic else self.sample(o, generator)
        out = a.cpu().numpy()
        return out[0] if single else out

    # -- frozen numpy copy for rollouts ----------------------------------------------------------
    def _numpy_head(self) -> Callable[[np.ndarray], np.ndarray]:
        """Snapshot of the network from normalised obs to its output (mean or logits), in numpy."""
        raise NotImplementedError

    def numpy_sampler(
        self, rng: np.random.Generator, *, deterministic: bool = False
    ) -> Callable[[np.ndarray], np.ndarray]:
        """A numpy copy of the policy, obs (B, obs_dim) -> acts (B, ...), for fast rollouts.

        The parameters are copied now: later updates of the module are not seen. Samples have
        the policy's distribution but come from `rng`, not from a torch generator.
        """
        mean_np = self.normalizer.mean.detach().cpu().numpy().astype(np.float64)
        std_np = self.normalizer.std.detach().cpu().numpy().astype(np.float64)
        head = self._numpy_head()
        out_dtype = np.dtype(np.int64) if self.discrete else np.dtype(str(self.dtype).removeprefix("torch."))
        draw = self._numpy_draw(rng, deterministic)

        def sampler(obs: np.ndarray) -> np.ndarray:
            x = (np.asarray(obs, dtype=np.float64) - mean_np) / std_np
            return draw(head(x)).astype(out_dtype, copy=False)

        return sampler

    def _numpy_draw(self, rng: np.random.Generator, deterministic: bool) -> Callable[[np.ndarray], np.ndarray]:
        return lambda out: out

    # -- flat parameters -------------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def get_flat(self) -> np.ndarray:
        """All trainable parameters as one float64 vector, in `parameters()` order (row-major)."""
        return torch.nn.utils.parameters_to_vector(self.parameters()).detach().to(torch.float64).numpy().copy()

    def set_flat(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=np.float64)
        if theta.shape != (self.n_params,):
            raise ValueError(f"theta has shape {theta.shape}, expected ({self.n_params},)")
        with torch.no_grad():
            torch.nn.utils.vector_to_parameters(torch.as_tensor(theta, dtype=self.dtype), self.parameters())


class GaussianPolicy(Policy):
    """Diagonal Gaussian with state-independent log-std: a = mu(x) + exp(log_std) * eps."""

    log_std: torch.Tensor

    def _init_log_std(self, init_std: float, learn_std: bool) -> None:
        """Called by subclasses after their mean parameters, so log_std comes last in `parameters()`."""
        if not init_std > 0:
            raise ValueError(f"init_std must be positive, got {init_std}")
        self.learn_std = bool(learn_std)
        log_std = torch.full((self.act_dim,), math.log(init_std), dtype=self.dtype)
        if self.learn_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)

    def _mu(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        return self._mu(self.normalizer(obs))

    @property
    def std(self) -> torch.Tensor:
        return self.log_std.exp()

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        mu = self.mean(obs)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
        return mu + self.std * eps

    def _numpy_draw(self, rng: np.random.Generator, deterministic: bool) -> Callable[[np.ndarray], np.ndarray]:
        if deterministic:
            return lambda mu: mu
        std = self.std.detach().cpu().numpy().astype(np.float64)
        return lambda mu: mu + std * rng.standard_normal(mu.shape)

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        mu = self.mean(obs)
        z = (act - mu) / self.std
        return (-0.5 * z.pow(2) - self.log_std - 0.5 * LOG_2PI).sum(-1)

    def entropy(self, obs: torch.Tensor) -> torch.Tensor:
        ent = (self.log_std + 0.5 * (1.0 + LOG_2PI)).sum()
        return ent.expand(obs.shape[0])


class LinearGaussianPolicy(GaussianPolicy):
    """a = K x + k + sigma * eps, eps ~ N(0, I). Parameters in order: K (act_dim, obs_dim), k, log_std.

    With `bias=False` and `learn_std=False` the flat parameter vector is exactly vec(K) (row-major),
    which is what the exact LQR gradient is taken with respect to.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        bias: bool = False,
        init_std: float = 1.0,
        learn_std: bool = False,
        init_gain: np.ndarray | None = None,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__(obs_dim, act_dim, dtype)
        self.bias = bool(bias)
        self.K = nn.Parameter(torch.zeros(act_dim, obs_dim, dtype=dtype))
        self.k = nn.Parameter(torch.zeros(act_dim, dtype=dtype)) if self.bias else None
        self._init_log_std(init_std, learn_std)
        if init_gain is not None:
            self.set_gain(init_gain)

    def set_gain(self, K: np.ndarray) -> None:
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (self.act_dim, self.obs_dim):
            raise ValueError(f"gain K has shape {K.shape}, expected ({self.act_dim}, {self.obs_dim})")
        with torch.no_grad():
            self.K.copy_(torch.as_tensor(K, dtype=self.dtype))

    def gain(self) -> np.ndarray:
        return self.K.detach().to(torch.float64).numpy().copy()

    def _mu(self, obs: torch.Tensor) -> torch.Tensor:
        mu = obs @ self.K.T
        return mu + self.k if self.k is not None else mu

    def _numpy_head(self) -> Callable[[np.ndarray], np.ndarray]:
        KT = self.gain().T.copy()
        k = self.k.detach().cpu().numpy().astype(np.float64) if self.k is not None else 0.0
        return lambda x: x @ KT + k

    def config(self) -> dict[str, Any]:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "bias": self.bias,
            "init_std": 1.0,
            "learn_std": self.learn_std,
            "dtype": str(self.dtype).removeprefix("torch."),
        }


class MLPGaussianPolicy(GaussianPolicy):
    """a = mu_theta(x) + sigma * eps with mu an MLP; state-independent learned (or fixed) log-std.

    With `squash` the mean is tanh of the network's output, so it stays inside [-1, 1] (the arms'
    normalised action range); the Gaussian noise is added after the squashing.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        hidden: Sequence[int] = (64, 64),
        activation: str = "tanh",
        init_std: float = 0.5,
        learn_std: bool = True,
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
        squash: bool = False,
    ) -> None:
        super().__init__(obs_dim, act_dim, dtype)
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        self.squash = bool(squash)
        with _seeded(seed):
            self.net = mlp([obs_dim, *self.hidden, act_dim], _ACTIVATIONS[activation], dtype)
            last = self.net[-1]
            assert isinstance(last, nn.Linear)
            # A small last layer starts the mean near zero (standard for policy-gradient MLPs).
            with torch.no_grad():
                last.weight.mul_(0.01)
                last.bias.zero_()
        self._init_log_std(init_std, learn_std)

    def _mu(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.net(obs)
        return torch.tanh(out) if self.squash else out

    def renormalize(self, mean: np.ndarray, std: np.ndarray) -> None:
        """Set the observation normaliser to new statistics without changing the policy: the first
        layer absorbs the change (W' = W diag(std' / std), b' = b + W (mean' - mean) / std), so
        mu(x) is the same function of x, up to rounding."""
        first = self.net[0]
        assert isinstance(first, nn.Linear)
        old_mean, old_std = self.normalizer.mean.clone(), self.normalizer.std.clone()
        self.normalizer.set(mean, std)
        new_mean, new_std = self.normalizer.mean, self.normalizer.std
        with torch.no_grad():
            shift = (new_mean - old_mean) / old_std
            first.bias.add_(first.weight @ shift.to(first.weight.dtype))
            first.weight.mul_((new_std / old_std).to(first.weight.dtype)[None, :])

    def _numpy_head(self) -> Callable[[np.ndarray], np.ndarray]:
        head = numpy_mlp(self.net)
        return (lambda x: np.tanh(head(x))) if self.squash else head

    def config(self) -> dict[str, Any]:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "learn_std": self.learn_std,
            "squash": self.squash,
            "dtype": str(self.dtype).removeprefix("torch."),
        }


class _Categorical:
    """For softmax policies over `n_actions` discrete actions, given their `logits(obs)`, shape
    (..., n_actions): sampling, log-likelihood, the most likely action and the entropy."""

    n_actions: int

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def probs(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.logits(obs), dim=-1)

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        p = self.probs(obs)
        return torch.multinomial(p.reshape(-1, self.n_actions), 1, generator=generator).reshape(p.shape[:-1])

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        logp = torch.log_softmax(self.logits(obs), dim=-1)
        return logp.gather(-1, act.long().reshape(logp.shape[:-1]).unsqueeze(-1)).squeeze(-1)

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        return self.logits(obs).argmax(-1)

    def entropy(self, obs: torch.Tensor) -> torch.Tensor:
        logp = torch.log_softmax(self.logits(obs), dim=-1)
        return -(logp.exp() * logp).sum(-1)


class SoftmaxPolicy(_Categorical, Policy):
    """pi(a | x) = softmax(W phi(x) + b)_a over `n_actions` discrete actions.

    phi is the identity (`hidden=()`, a linear-softmax policy) or an MLP.
    """

    discrete = True

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        *,
        hidden: Sequence[int] = (),
        activation: str = "tanh",
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
    ) -> None:
        super().__init__(obs_dim, 1, dtype)
        if n_actions < 2:
            raise ValueError(f"n_actions must be at least 2, got {n_actions}")
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        self.n_actions = int(n_actions)
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        with _seeded(seed):
            self.net = mlp([obs_dim, *self.hidden, n_actions], _ACTIVATIONS[activation], dtype)
            last = self.net[-1]
            assert isinstance(last, nn.Linear)
            with torch.no_grad():
                if self.hidden:
                    last.weight.mul_(0.01)
                else:
                    last.weight.zero_()
                last.bias.zero_()

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.normalizer(obs))

    def _numpy_head(self) -> Callable[[np.ndarray], np.ndarray]:
        return numpy_mlp(self.net)

    def _numpy_draw(self, rng: np.random.Generator, deterministic: bool) -> Callable[[np.ndarray], np.ndarray]:
        return _categorical_draw(rng, deterministic)

    def config(self) -> dict[str, Any]:
        return {
            "obs_dim": self.obs_dim,
            "n_actions": self.n_actions,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "dtype": str(self.dtype).removeprefix("torch."),
        }


class TabularSoftmaxPolicy(_Categorical, Policy):
    """pi(a | s) = softmax(theta[s]) for integer states s in [0, n_states): obs are (B,) ints."""

    discrete = True

    def __init__(self, n_states: int, n_actions: int, *, dtype: torch.dtype = torch.float64) -> None:
        super().__init__(1, 1, dtype)
        if n_states < 1 or n_actions < 2:
            raise ValueError(f"need n_states >= 1 and n_actions >= 2, got {n_states}, {n_actions}")
        self.n_states = int(n_states)
        self.n_actions = int(n_actions)
        self.theta = nn.Parameter(torch.zeros(n_states, n_actions, dtype=dtype))

    def obs_tensor(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        t = torch.as_tensor(obs).long()
        if t.ndim > 1 or (t.numel() and (int(t.min()) < 0 or int(t.max()) >= self.n_states)):
            raise ValueError(f"states must be integers in [0, {self.n_states}) of shape (B,) or ()")
        return t

    @torch.no_grad()
    def act(
        self, obs: np.ndarray, *, deterministic: bool = True, generator: torch.Generator | None = None
    ) -> np.ndarray:
        s = self.obs_tensor(obs)
        single = s.ndim == 0
        s = s.reshape(-1)
        a = self.mean(s) if deterministic else self.sample(s, generator)
        out = a.numpy()
        return out[0] if single else out

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        return self.theta[obs.long().reshape(-1)]

    def numpy_sampler(
        self, rng: np.random.Generator, *, deterministic: bool = False
    ) -> Callable[[np.ndarray], np.ndarray]:
        table = self.theta.detach().cpu().numpy().astype(np.float64)
        draw = _categorical_draw(rng, deterministic)
        return lambda obs: draw(table[np.asarray(obs, dtype=np.int64).reshape(-1)])

    def config(self) -> dict[str, Any]:
        return {"n_states": self.n_states, "n_actions": self.n_actions, "dtype": str(self.dtype).removeprefix("torch.")}


class _NoDensity:
    """For deterministic policies: `sample` is the mean, and `log_prob` raises (no density, so no
    likelihood-ratio estimator can use them; finite differences and behaviour cloning can)."""

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.mean(obs)  # type: ignore[attr-defined]

    def log_prob(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        raise TypeError(f"{type(self).__name__} has no density: use a Gaussian or softmax policy for likelihood "
                        "ratios")


class DeterministicPolicy(_NoDensity, Policy):
    """a = f_theta(x), an MLP (or a linear map with `hidden=()`); `sample` returns the mean.

    `log_prob` raises: a deterministic policy has no density, so likelihood-ratio estimators
    cannot use it (finite differences and behaviour cloning can).
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        hidden: Sequence[int] = (64, 64),
        activation: str = "tanh",
        dtype: torch.dtype = torch.float32,
        seed: int | None = None,
    ) -> None:
        super().__init__(obs_dim, act_dim, dtype)
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        with _seeded(seed):
            self.net = mlp([obs_dim, *self.hidden, act_dim], _ACTIVATIONS[activation], dtype)

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.normalizer(obs))

    def _numpy_head(self) -> Callable[[np.ndarray], np.ndarray]:
        return numpy_mlp(self.net)

    def config(self) -> dict[str, Any]:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "dtype": str(self.dtype).removeprefix("torch."),
        }


def rbf_weights(centres: torch.Tensor, targets: torch.Tensor, ell: torch.Tensor, noise_sd: float) -> torch.Tensor:
    """beta = (K_cc + sn^2 I)^-1 t per output, K_cc the SE kernel (signal sd 1) of the centres at
    output u's length-scales. Shapes: centres (n, D), targets (n, U), ell (U, D) -> beta (n, U)."""
    c = centres.unsqueeze(0) / ell.unsqueeze(1)  # (U, n, D)
    d2 = ((c.unsqueeze(2) - c.unsqueeze(1)) ** 2).sum(3)
    K = torch.exp(-0.5 * d2) + noise_sd**2 * torch.eye(len(centres), dtype=centres.dtype)
    return torch.linalg.solve(K, targets.T.unsqueeze(2)).squeeze(2).T


def rbf_network(x: torch.Tensor, centres: torch.Tensor, beta: torch.Tensor, ell: torch.Tensor) -> torch.Tensor:
    """a_u(x) = sum_i beta_iu exp(-|(x - c_i) / ell_u|^2 / 2). Shapes: x (B, D) -> (B, U)."""
    diff = x.unsqueeze(1).unsqueeze(0) - centres.unsqueeze(0).unsqueeze(0)  # (1, B, n, D)
    d2 = ((diff / ell.view(len(ell), 1, 1, -1)) ** 2).sum(3)  # (U, B, n)
    return torch.einsum("ubn,nu->bu", torch.exp(-0.5 * d2), beta)


def sine_saturation(a: Any, u_max: Any) -> Any:
    """u = u_max (9 sin a + sin 3a) / 8: a smooth squashing onto [-u_max, u_max] (PILCO, Deisenroth
    & Rasmussen 2011, eq. 8), for numpy arrays or torch tensors."""
    lib = torch if isinstance(a, torch.Tensor) else np
    return u_max * (9 * lib.sin(a) + lib.sin(3 * a)) / 8


class RBFNetworkPolicy(_NoDensity, Policy):
    """PILCO's deterministic policy: u = sine_saturation(a(x), u_max), a a radial-basis network
    (`rbf_network`, weights `rbf_weights` of its centres and targets, noise sd `noise_sd`) on
    x = obs[inputs], the observation entries the policy sees, in its order. Parameters: centres
    (n_basis, D), targets (n_basis, act_dim), log_ell (act_dim, D). `sample` returns the mean and
    `log_prob` raises, as for `DeterministicPolicy`. `policysearch.modelbased.pilco.export_policy`
    writes a trained PILCO policy into one."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        *,
        n_basis: int,
        inputs: Sequence[int],
        u_max: Sequence[float],
        noise_sd: float = 0.01,
        dtype: torch.dtype = torch.float64,
    ) -> None:
        super().__init__(obs_dim, act_dim, dtype)
        self.inputs = tuple(int(i) for i in inputs)
        self.u_max = tuple(float(u) for u in u_max)
        if n_basis < 1 or any(not 0 <= i < obs_dim for i in self.inputs) or not self.inputs:
            raise ValueError(f"RBFNetworkPolicy needs n_basis >= 1 (got {n_basis}) and inputs indexing the "
                             f"{obs_dim} observation entries (got {self.inputs})")
        if len(self.u_max) != act_dim or any(not u > 0 for u in self.u_max):
            raise ValueError(f"u_max must be {act_dim} positive bounds, got {self.u_max}")
        self.noise_sd = float(noise_sd)
        D = len(self.inputs)
        self.centres = nn.Parameter(torch.zeros(n_basis, D, dtype=dtype))
        self.targets = nn.Parameter(torch.zeros(n_basis, act_dim, dtype=dtype))
        self.log_ell = nn.Parameter(torch.zeros(act_dim, D, dtype=dtype))

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.normalizer(obs)[..., list(self.inputs)]
        ell = torch.exp(self.log_ell)
        a = rbf_network(x, self.centres, rbf_weights(self.centres, self.targets, ell, self.noise_sd), ell)
        return sine_saturation(a, torch.tensor(self.u_max, dtype=self.dtype))

    def _numpy_head(self) -> Callable[[np.ndarray], np.ndarray]:
        with torch.no_grad():
            ell = torch.exp(self.log_ell)
            beta = rbf_weights(self.centres, self.targets, ell, self.noise_sd).numpy().copy()
            ell_np, c = ell.numpy().copy(), self.centres.detach().numpy().copy()
        idx, u_max = list(self.inputs), np.array(self.u_max)

        def head(x: np.ndarray) -> np.ndarray:
            d = (x[:, None, None, idx] - c[None, None]) / ell_np[None, :, None]  # (B, U, n, D)
            a = np.einsum("bun,nu->bu", np.exp(-0.5 * (d**2).sum(-1)), beta)
            return sine_saturation(a, u_max)

        return head

    def config(self) -> dict[str, Any]:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "n_basis": len(self.centres),
            "inputs": list(self.inputs),
            "u_max": list(self.u_max),
            "noise_sd": self.noise_sd,
            "dtype": str(self.dtype).removeprefix("torch."),
        }


def _categorical_draw(rng: np.random.Generator, deterministic: bool) -> Callable[[np.ndarray], np.ndarray]:
    """argmax of the logits, or an exact categorical sample by the Gumbel-max trick."""
    if deterministic:
        return lambda logits: np.argmax(logits, axis=-1)
    return lambda logits: np.argmax(logits + rng.gumbel(size=logits.shape), axis=-1)


class _seeded:
    """Context manager: fork torch's global RNG and seed it, so initialisation is reproducible."""

    def __init__(self, seed: int | None) -> None:
        self.seed = seed
        self._fork: Any = None

    def __enter__(self) -> None:
        if self.seed is not None:
            self._fork = torch.random.fork_rng(devices=[])
            self._fork.__enter__()
            torch.manual_seed(self.seed)

    def __exit__(self, *exc: object) -> None:
        if self._fork is not None:
            self._fork.__exit__(*exc)


POLICY_CLASSES: dict[str, type[Policy]] = {
    cls.__name__: cls
    for cls in (LinearGaussianPolicy, MLPGaussianPolicy, SoftmaxPolicy, TabularSoftmaxPolicy, DeterministicPolicy,
                RBFNetworkPolicy)
}


def save_policy(policy: Policy, path: str | os.PathLike[str], *, meta: dict[str, Any] | None = None) -> None:
    """Write class, constructor config and state (parameters and normaliser buffers) atomically.

    `meta`: what the policy was trained for (e.g. `{"env_id": ..., "env_kwargs": {...}, "algo": ...}`),
    plain str/int/float/bool/None values, lists and dicts of them; `policy_meta` reads it back.
    """
    name = type(policy).__name__
    if name not in POLICY_CLASSES:
        raise TypeError(f"cannot save a {name}; known policy classes: {sorted(POLICY_CLASSES)}")
    payload = {"format": "policy-search-suite/policy", "version": 1, "class": name,
               "config": policy.config(), "state_dict": policy.state_dict(), "meta": _plain_meta(meta or {}, "meta")}
    with atomic_write(path) as f:
        torch.save(payload, f)


def _plain_meta(value: Any, where: str) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain_meta(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain_meta(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if value is None or isinstance(value, str | bool | int | float):
        return value
    raise TypeError(f"policy {where} must be plain data (str, int, float, bool, None, lists, dicts), "
                    f"got {type(value).__name__}")


def _payload(path: str | os.PathLike[str]) -> dict[str, Any]:
    try:
        payload = torch.load(path, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as exc:
        if isinstance(exc, FileNotFoundError | IsADirectoryError):
            raise
        raise ValueError(f"{path} is not a policy file written by save_policy ({type(exc).__name__})") from exc
    if not isinstance(payload, dict) or payload.get("format") != "policy-search-suite/policy":
        raise ValueError(f"{path} is not a policy file written by save_policy")
    return payload


def policy_meta(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The `meta` a policy file was saved with ({} for files saved without)."""
    return dict(_payload(path).get("meta") or {})


def load_policy(path: str | os.PathLike[str]) -> Policy:
    """Rebuild a policy written by `save_policy`; parameters and normaliser are restored exactly."""
    payload = _payload(path)
    cls = POLICY_CLASSES.get(payload["class"])
    if cls is None:
        raise ValueError(f"{path}: unknown policy class {payload['class']!r}")
    config = dict(payload["config"])
    config["dtype"] = getattr(torch, config.get("dtype", "float32"))
    policy = cls(**config)
    policy.load_state_dict(payload["state_dict"])
    return policy
