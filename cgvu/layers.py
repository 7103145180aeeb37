"""Building blocks of the CGVU generator (paper sec. 3.2-3.3, eqs. 2-6).

Sine FC layer (eq. 2): phi(x) = sin(omega_0 (W x + b)). The paper's layer is sin(W x + b) with
PyTorch's default initialisation (sec. 4.1: "We initialise both generator and discriminator
parameters with Pytorch default setting"); it cites SIREN (Sitzmann et al. 2020) only for the claim
that sine networks converge faster. So the paper configuration is omega_0 = 1 and
``init="torch"`` (nn.Linear's default: W, b ~ U(-1/sqrt(n), 1/sqrt(n)), n = fan-in). The SIREN
variant (omega_0 = 30, W ~ U(-1/n, 1/n) in a first layer and U(-sqrt(6/n)/omega_0, sqrt(6/n)/omega_0)
after it, Sitzmann et al. sec. 3.2) is a named switch (``ModelConfig.sine_init = "siren"``).

State-regularised residual FC module (SRRFC), the paper's eqs. 3-6. Module i receives x_i, the
output of the FC layer before it (the tanh input layer for the first module):
    e_k   = x_i . s_k                               (B, K)  scores against K learnable states (eqs. 3-4)
    alpha = softmax((e + g) / T), g ~ Gumbel(0, 1)  (B, K)  Gumbel-softmax selection (eq. 4)
    s_new = sum_k alpha_k s_k                       (B, H)  the state mixture (eq. 5)
    x_i+1 = phi_i+1(x_i + s_new)                    (B, H)  eq. 6, "with residual"
    x_i+1 = phi_i+1(s_new)                                  "without residual" (sec. 4.2)
phi_i+1 is the module's own affine + activation layer (sine, or ReLU in the Fig. 4 ablation).
With states off (``use_states=False``) a module is a plain FC layer x_i+1 = phi_i+1(x_i): the
generator is then the plain FC stack of Fig. 4 ("fully connected networks").

``form="outer"`` is cgvu 0.1's reading, kept so its checkpoints still load: u = phi(x_i),
alpha from u . s_k, x_i+1 = x_i + sin(u + s_new). It is not the paper's.

The Gumbel noise g is drawn by the caller from a ``torch.Generator`` (``F.gumbel_softmax`` takes
none), so sampling is reproducible. A forced state (index k >= 0 per row) replaces alpha with the
one-hot e_k.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import nn

from cgvu.config import SINE_INITS, SRRFC_FORMS

OUTER_FORM_REMOVAL = "2027-06-30"  # the date after which srrfc_form='outer' may be removed


class SineLayer(nn.Module):
    """sin(omega_0 (W x + b)) (eq. 2). ``init="torch"``: nn.Linear's default (the paper);
    ``init="siren"``: Sitzmann et al. 2020 sec. 3.2 (weights only; biases keep the default)."""

    def __init__(self, in_features: int, out_features: int, omega_0: float = 1.0, is_first: bool = False, init: str = "torch"):
        super().__init__()
        if init not in SINE_INITS:
            raise ValueError(f"sine_init must be one of {SINE_INITS}, got {init!r}")
        self.omega_0 = float(omega_0)
        self.linear = nn.Linear(in_features, out_features)
        if init == "siren":
            bound = 1.0 / in_features if is_first else math.sqrt(6.0 / in_features) / self.omega_0
            with torch.no_grad():
                self.linear.weight.uniform_(-bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., in_features) -> (..., out_features): sin(omega_0 (W x + b))."""
        u = nn.functional.linear(x, self.linear.weight, self.linear.bias)  # = self.linear(x), no hook overhead
        return torch.sin(u if self.omega_0 == 1.0 else self.omega_0 * u)


def dense(
    in_features: int, out_features: int, activation: str, omega_0: float = 1.0, is_first: bool = False, init: str = "torch"
) -> nn.Module:
    """A hidden FC layer with the configured activation."""
    if activation == "sine":
        return SineLayer(in_features, out_features, omega_0, is_first, init)
    if activation == "relu":
        return nn.Sequential(nn.Linear(in_features, out_features), nn.ReLU())
    raise ValueError(f"activation must be 'sine' or 'relu', got {activation!r}")


def gumbel_noise(shape, generator: torch.Generator | None, device=None) -> torch.Tensor:
    """Standard Gumbel samples -log(-log U), U ~ U(0, 1), from ``generator``."""
    u = torch.rand(shape, generator=generator, device=device)
    return -torch.log(-torch.log(u.clamp(1e-10, 1.0 - 1e-7)))


def select_state(
    x: torch.Tensor,
    states: torch.Tensor,
    temperature: float,
    noise: torch.Tensor | None,
    force: torch.Tensor | None,
    score_scale: float = 1.0,
    hard: bool = False,
) -> torch.Tensor:
    """alpha (B, K) = softmax((score_scale x . s_k + g) / T) (eqs. 3-4), one-hot e_k where force >= 0.
    ``hard`` (model.hard_states): the one-hot argmax of the same scores, with the softmax's
    gradient (straight-through)."""
    scores = x @ states.t()
    if score_scale != 1.0:
        scores = scores * score_scale
    if noise is not None:
        scores = scores + noise
    alpha = torch.softmax(scores / temperature, dim=-1)
    if hard:
        onehot = nn.functional.one_hot(alpha.argmax(dim=-1), states.shape[0]).to(alpha.dtype)
        alpha = onehot + alpha - alpha.detach()  # the value one-hot, the gradient the softmax's
    if force is not None:
        forced = force >= 0
        if forced.any():
            onehot = nn.functional.one_hot(force.clamp(min=0), states.shape[0]).to(alpha.dtype)
            alpha = torch.where(forced[:, None], onehot, alpha)
    return alpha


def spread_states(states: torch.Tensor, spread: float) -> torch.Tensor:
    """The states a module mixes with ``model.state_spread`` g: s_mean + g (s_k - s_mean), s_mean
    their mean. Alphas sum to 1, so mixing these is s_mean + g (sum_k alpha_k s_k - s_mean); g = 1
    returns ``states`` itself (eq. 5 as printed)."""
    if spread == 1.0:
        return states
    mean = states.mean(dim=0, keepdim=True)
    return mean + spread * (states - mean)


def srrfc_step(
    x: torch.Tensor,
    states: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor,
    sine: bool,
    omega_0: float,
    residual: bool,
    temperature: float,
    noise: torch.Tensor | None,
    force: torch.Tensor | None,
    score_scale: float = 1.0,
    hard: bool = False,
    spread: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One SRRFC module as the paper prints it (eqs. 3-6): (x_next, alpha), what ``SRRFC.forward``
    computes. Sampling (``cgvu.sampling``, ``Generator.sample``) regroups the same arithmetic
    for speed; a test holds the two to float rounding of each other. ``hard``: one state a
    module (:func:`select_state`); ``spread``: the mixture moved from the states' mean
    (:func:`spread_states`, sampling only)."""
    alpha = select_state(x, states, temperature, noise, force, score_scale, hard)  # eqs. 3-4 on x_i
    s_new = alpha @ spread_states(states, spread)  # eq. 5 (spread 1: as printed)
    u = nn.functional.linear(x + s_new if residual else s_new, weight, bias)  # eq. 6: phi_{i+1}(...)
    if sine:
        return torch.sin(u if omega_0 == 1.0 else omega_0 * u), alpha
    return torch.relu(u), alpha


class SRRFC(nn.Module):
    """State-regularised residual FC module (see the module docstring for the equations)."""

    def __init__(
        self,
        hidden: int,
        n_states: int = 5,
        activation: str = "sine",
        omega_0: float = 1.0,
        is_first: bool = False,
        use_states: bool = True,
        residual: bool = True,
        state_init: float = 0.5,
        init: str = "torch",
        form: str = "paper",
        hard: bool = False,
    ):
        super().__init__()
        if form not in SRRFC_FORMS:
            raise ValueError(f"srrfc_form must be one of {SRRFC_FORMS}, got {form!r}")
        if form == "outer":
            warnings.warn(
                "srrfc_form='outer' (cgvu 0.1's SRRFC, checkpoint format 1) is deprecated and will be removed "
                f"after {OUTER_FORM_REMOVAL}: retrain the model with this cgvu",
                DeprecationWarning,
                stacklevel=2,
            )
        self.fc = dense(hidden, hidden, activation, omega_0, is_first, init)  # phi_{i+1}
        self.activation = activation
        self.use_states = use_states
        self.residual = residual
        self.form = form
        self.n_states = n_states
        self.hard = hard  # model.hard_states: one state a module (select_state)
        # K learnable states, U[-0.5, 0.5] (paper sec. 3.2)
        self.states = nn.Parameter(torch.empty(n_states, hidden).uniform_(-state_init, state_init))
        if not use_states:
            self.states.requires_grad_(False)

    def select(
        self,
        x: torch.Tensor,
        temperature: float,
        noise: torch.Tensor | None,
        force: torch.Tensor | None,
        score_scale: float = 1.0,
    ) -> torch.Tensor:
        """alpha (B, K): Gumbel-softmax over x . s_k (eqs. 3-4), one-hot where forced.
        ``score_scale`` multiplies the scores before the noise is added (sampling temperature; see
        ``cgvu.model.selection_args``)."""
        return select_state(x, self.states, temperature, noise, force, score_scale, self.hard)

    def step_params(self) -> tuple:
        """What :func:`srrfc_step` and the rollout's fast path need, looked up once: states, the
        affine weight and bias, whether the activation is sine, omega_0, the residual switch."""
        lin = self.fc.linear if isinstance(self.fc, SineLayer) else self.fc[0]
        omega = self.fc.omega_0 if isinstance(self.fc, SineLayer) else 1.0
        return self.states, lin.weight, lin.bias, self.activation == "sine", omega, self.residual

    def forward(
        self,
        x: torch.Tensor,
        temperature: float,
        noise: torch.Tensor | None = None,
        force: torch.Tensor | None = None,
        score_scale: float = 1.0,
        spread: float = 1.0,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """x (..., H); noise (..., K) Gumbel samples or None (plain softmax); force (...,) state
        index or -1; spread: ``model.state_spread`` (sampling; :func:`spread_states`). Returns
        x_next (..., H) and alpha (..., K) (None when states are off)."""
        if not self.use_states:
            u = self.fc(x)
            if self.form == "outer" and self.residual:
                return x + u, None
            return u, None
        if self.form == "outer":  # cgvu 0.1 (not the paper): u = phi(x); x + sin(u + s_new)
            u = self.fc(x)
            alpha = self.select(u, temperature, noise, force, score_scale)
            h = self._phi(u + alpha @ spread_states(self.states, spread))
            return (x + h if self.residual else h), alpha
        return srrfc_step(x, *self.step_params(), temperature, noise, force, score_scale, self.hard, spread)  # eqs. 3-6

    def _phi(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sin(x) if self.activation == "sine" else torch.relu(x)
