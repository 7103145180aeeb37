"""Building blocks of the CGVU generator (paper sec. 3.2-3.3).

SIREN sine layer (Sitzmann et al., "Implicit Neural Representations with Periodic Activation
Functions", NeurIPS 2020, sec. 3.2 "Distribution of activations, frequencies, and a principled
initialization scheme"): y = sin(omega_0 (W x + b)), omega_0 = 30; weights ~ U(-1/n, 1/n) in the
first layer and U(-sqrt(6/n)/omega_0, sqrt(6/n)/omega_0) after it (n = fan-in).
Bias init (the paper leaves it open; decision): PyTorch's nn.Linear default U(-1/sqrt(n), 1/sqrt(n)),
as in the SIREN reference code, which never re-initialises biases.

State-regularised residual FC module (SRRFC, CGVU eqs. 3-6), our reading:
    u     = phi(FC(x))                         (B, H)  the module's feature
    e_k   = u . s_k                            (B, K)  scores against K learnable states s_k (eq. 3)
    alpha = softmax((e + g) / T), g ~ Gumbel    (B, K)  Gumbel-softmax selection (eq. 4)
    s_new = sum_k alpha_k s_k                  (B, H)  the new state (eq. 5)
    x_out = x + phi(u + s_new)                 (B, H)  residual update (eq. 6)
phi is the module's activation: a plain sine for the second application (its input is already in
the sine layer's output range, no omega_0), ReLU in the ReLU ablation. The Gumbel noise g is drawn
by the caller from a ``torch.Generator`` (``F.gumbel_softmax`` takes none), so sampling is
reproducible. A forced state (index k >= 0 per row) replaces alpha with the one-hot e_k.
"""
from __future__ import annotations

import math

import torch
from torch import nn


class SineLayer(nn.Module):
    """sin(omega_0 * (W x + b)) with SIREN initialisation (Sitzmann et al. 2020, sec. 3.2)."""

    def __init__(self, in_features: int, out_features: int, omega_0: float = 30.0, is_first: bool = False):
        super().__init__()
        self.omega_0 = omega_0
        self.linear = nn.Linear(in_features, out_features)  # bias keeps nn.Linear's default init
        bound = 1.0 / in_features if is_first else math.sqrt(6.0 / in_features) / omega_0
        with torch.no_grad():
            self.linear.weight.uniform_(-bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sin(self.omega_0 * self.linear(x))


def dense(in_features: int, out_features: int, activation: str, omega_0: float, is_first: bool) -> nn.Module:
    """A hidden FC layer with the configured activation."""
    if activation == "sine":
        return SineLayer(in_features, out_features, omega_0, is_first)
    if activation == "relu":
        return nn.Sequential(nn.Linear(in_features, out_features), nn.ReLU())
    raise ValueError(f"activation must be 'sine' or 'relu', got {activation!r}")


def gumbel_noise(shape, generator: torch.Generator | None, device=None) -> torch.Tensor:
    """Standard Gumbel samples -log(-log U), U ~ U(0, 1), from ``generator``."""
    u = torch.rand(shape, generator=generator, device=device)
    return -torch.log(-torch.log(u.clamp(1e-10, 1.0 - 1e-7)))


class SRRFC(nn.Module):
    """State-regularised residual FC module (see the module docstring for the equations)."""

    def __init__(self, hidden: int, n_states: int = 5, activation: str = "sine", omega_0: float = 30.0,
                 is_first: bool = False, use_states: bool = True, residual: bool = True, state_init: float = 0.5):
        super().__init__()
        self.fc = dense(hidden, hidden, activation, omega_0, is_first)
        self.activation = activation
        self.use_states = use_states
        self.residual = residual
        self.n_states = n_states
        # K learnable states, U[-0.5, 0.5] (paper sec. 3.2)
        self.states = nn.Parameter(torch.empty(n_states, hidden).uniform_(-state_init, state_init))
        if not use_states:
            self.states.requires_grad_(False)

    def phi(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sin(x) if self.activation == "sine" else torch.relu(x)

    def forward(self, x: torch.Tensor, temperature: float, noise: torch.Tensor | None = None,
                force: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """x (B, H); noise (B, K) Gumbel samples or None (plain softmax); force (B,) state index or -1.

        Returns x_out (B, H) and alpha (B, K) (None when states are off)."""
        u = self.fc(x)  # (B, H)
        if not self.use_states:
            return (x + u if self.residual else u), None
        scores = u @ self.states.t()  # (B, K)  eq. 3
        if noise is not None:
            scores = scores + noise
        alpha = torch.softmax(scores / temperature, dim=-1)  # (B, K)  eq. 4
        if force is not None:
            forced = force >= 0
            if forced.any():
                onehot = nn.functional.one_hot(force.clamp(min=0), self.n_states).to(alpha.dtype)
                alpha = torch.where(forced[:, None], onehot, alpha)
        s_new = alpha @ self.states  # (B, H)  eq. 5
        h = self.phi(u + s_new)  # eq. 6
        return (x + h if self.residual else h), alpha
