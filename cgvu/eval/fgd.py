"""FGD, the Frechet Gesture Distance (Yoon et al. 2020, as GENEA reports it): a small 1-D
convolutional autoencoder trained on natural motion windows encodes generated and natural windows;
the Frechet distance between the two sets of latent vectors is the score (lower: closer to natural).
Decisions and the network are documented beside the code below; ``cgvu.eval.evaluate`` trains one
encoder per window length on the training split (cached by content) and scores the test split.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np
import scipy.linalg
import torch
from numpy.lib.stride_tricks import sliding_window_view
from torch import nn

from cgvu.eval.metrics import _check_positions
from cgvu.io import atomic_path
from cgvu.threads import one_torch_thread

# ---------------------------------------------------------------------------------------------
# FGD: Frechet Gesture Distance
# ---------------------------------------------------------------------------------------------

FGD_LATENT_DIM = 32  # the field's FGD autoencoder latent size
FGD_STD_FLOOR_CM = 1.0  # per-coordinate std floor: the Hips (always 0 in hip-centric input) and
#                         other near-constant coordinates would otherwise turn tiny offsets huge
FGD_FORMAT = "cgvu-fgd-1"


def clip_windows(clip: np.ndarray, window: int, stride: int | None = None) -> np.ndarray:
    """Windows (N, D, window) float32 of a clip (T, J, 3) flattened per frame (D = 3J), starting at
    frames 0, stride, 2*stride, ... (default stride window // 2); N = 0 if T < window."""
    clip = _check_positions(clip, 1, "clip")
    if window < 1 or (stride is not None and stride < 1):
        raise ValueError(f"window and stride must be >= 1, got {window} and {stride}")
    stride = max(1, window // 2) if stride is None else stride
    flat = clip.reshape(len(clip), -1)  # (T, D)
    if len(flat) < window:
        return np.zeros((0, flat.shape[1], window), dtype=np.float32)
    return sliding_window_view(flat, window, axis=0)[::stride].astype(np.float32)  # (N, D, W)


class FGDEncoder(nn.Module):
    """1-D conv autoencoder over windows of flattened joint positions; the 32-d bottleneck is the
    FGD feature space.

    Input to :meth:`encode`: raw windows (B, D, W) in cm (D = 3 * joints, hip-centric upper body);
    they are normalised with the per-coordinate ``mean``/``std`` buffers (set by training, saved
    with the weights). Architecture (window W, hidden width H):

        encoder: conv3(D->H) . conv4/2(H->H) . conv4/2(H->H)  -> (B, H, W//4) -> linear -> (B, 32)
        decoder: linear -> (B, H, W//4) -> linear upsample to W -> conv3(H->H) . conv3(H->D)

    LeakyReLU(0.2) between layers; no normalisation layers, so a window's feature does not depend
    on its batch.
    """

    def __init__(
        self,
        n_features: int,
        window: int,
        latent_dim: int = FGD_LATENT_DIM,
        hidden: int = 64,
        generator: torch.Generator | None = None,
    ):
        super().__init__()
        if window < 8:
            raise ValueError(f"window must be >= 8 frames, got {window}")
        if n_features < 1 or latent_dim < 1 or hidden < 1:
            raise ValueError("n_features, latent_dim and hidden must be positive")
        self.config = {
            "format": FGD_FORMAT,
            "n_features": int(n_features),
            "window": int(window),
            "latent_dim": int(latent_dim),
            "hidden": int(hidden),
        }
        self.reduced = window // 4  # length after two stride-2 convs (k=4, p=1 halves, floor)
        with torch.random.fork_rng(devices=[]):  # default inits draw from the global RNG: undo that
            self.enc = nn.Sequential(
                nn.Conv1d(n_features, hidden, 3, padding=1),
                nn.LeakyReLU(0.2),
                nn.Conv1d(hidden, hidden, 4, stride=2, padding=1),
                nn.LeakyReLU(0.2),
                nn.Conv1d(hidden, hidden, 4, stride=2, padding=1),
                nn.LeakyReLU(0.2),
            )
            self.to_latent = nn.Linear(hidden * self.reduced, latent_dim)
            self.from_latent = nn.Linear(latent_dim, hidden * self.reduced)
            self.dec = nn.Sequential(
                nn.LeakyReLU(0.2),
                nn.Conv1d(hidden, hidden, 3, padding=1),
                nn.LeakyReLU(0.2),
                nn.Conv1d(hidden, n_features, 3, padding=1),
            )
        self.register_buffer("mean", torch.zeros(n_features))
        self.register_buffer("std", torch.ones(n_features))
        self.reset_parameters(generator if generator is not None else torch.Generator().manual_seed(0))

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator) -> None:
        """PyTorch's default layer init (kaiming-uniform a=sqrt(5), bias U(+-1/sqrt(fan_in))), drawn
        from ``generator`` instead of the global RNG."""
        for m in self.modules():
            if isinstance(m, (nn.Conv1d, nn.Linear)):
                nn.init.kaiming_uniform_(m.weight, a=math.sqrt(5), generator=generator)
                bound = 1.0 / math.sqrt(m.weight[0].numel())
                nn.init.uniform_(m.bias, -bound, bound, generator=generator)

    @property
    def window(self) -> int:
        """Frames per window (W)."""
        return self.config["window"]

    @property
    def n_features(self) -> int:
        """Coordinates per frame (D = 3 * joints)."""
        return self.config["n_features"]

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        """Raw windows (B, D, W) in cm -> normalised per coordinate with the saved mean and std."""
        return (x - self.mean[:, None]) / self.std[:, None]  # (B, D, W)

    def encode_normalised(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised windows (B, D, W) -> FGD features (B, 32)."""
        h = self.enc(x)  # (B, H, W//4)
        return self.to_latent(h.flatten(1))  # (B, 32)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised windows (B, D, W) -> (reconstruction (B, D, W), latent (B, 32))."""
        z = self.encode_normalised(x)
        h = self.from_latent(z).view(len(z), -1, self.reduced)  # (B, H, W//4)
        h = nn.functional.interpolate(h, size=self.window, mode="linear", align_corners=False)
        return self.dec(h), z

    @torch.no_grad()
    def encode(self, windows: np.ndarray | torch.Tensor, batch_size: int = 1024) -> np.ndarray:
        """Raw windows (N, D, W) in cm -> features (N, latent_dim) float64."""
        x = torch.as_tensor(np.asarray(windows, dtype=np.float32))
        if x.ndim != 3 or x.shape[1:] != (self.n_features, self.window):
            raise ValueError(f"windows must be (N, {self.n_features}, {self.window}), got {tuple(x.shape)}")
        was_training = self.training
        self.eval()
        with one_torch_thread():
            out = [self.encode_normalised(self.normalise(x[i : i + batch_size])) for i in range(0, len(x), batch_size)]
        self.train(was_training)
        return torch.cat(out).double().numpy() if out else np.zeros((0, self.config["latent_dim"]))

    def features(self, clips: Sequence[np.ndarray]) -> np.ndarray:
        """FGD features (N, latent_dim) of all windows (stride window // 2) of clips (T_i, J', 3)."""
        return self.encode(_windows_of(clips, self.window, self.n_features))

    def save(self, path: str | os.PathLike) -> Path:
        """Write {"config": JSON-able dict, "state_dict": tensors}; loadable with weights_only=True."""
        with atomic_path(path) as tmp:
            torch.save({"config": dict(self.config), "state_dict": self.state_dict()}, tmp)
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "FGDEncoder":
        """Read a trained encoder (in eval mode); raises ValueError for a file of another format."""
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        cfg = ckpt.get("config", {}) if isinstance(ckpt, dict) else {}
        if cfg.get("format") != FGD_FORMAT:
            raise ValueError(f"{path}: not a {FGD_FORMAT} checkpoint (config {cfg!r})")
        enc = cls(cfg["n_features"], cfg["window"], cfg["latent_dim"], cfg["hidden"])
        enc.load_state_dict(ckpt["state_dict"])
        return enc.eval()


def _windows_of(clips: Sequence[np.ndarray], window: int, n_features: int | None = None) -> np.ndarray:
    if isinstance(clips, np.ndarray) and clips.ndim == 3:
        raise ValueError("pass a list of (T, J, 3) clips, not a single clip")
    if len(clips) == 0:
        raise ValueError("no clips")
    wins = [clip_windows(c, window) for c in clips]
    dims = {w.shape[1] for w in wins}
    if len(dims) != 1 or (n_features is not None and dims != {n_features}):
        raise ValueError(
            f"clips have 3*J = {sorted(dims)} features; expected one value"
            + (f" equal to {n_features}" if n_features is not None else "")
        )
    out = np.concatenate(wins)
    if len(out) == 0:
        raise ValueError(f"no clip has the {window} frames a window needs (longest: {max(len(c) for c in clips)} frames)")
    return out


def train_fgd_autoencoder(
    clips: Sequence[np.ndarray],
    window: int,
    epochs: int = 60,
    seed: int = 0,
    batch_size: int = 64,
    lr: float = 1e-3,
    hidden: int = 64,
) -> FGDEncoder:
    """Train the FGD autoencoder on natural clips, list of (T_i, J', 3) hip-centric upper-body
    positions in cm (:func:`upper_body_positions`), windows of ``window`` frames (the field uses
    30 and 60) with stride window // 2.

    Reconstruction MSE in normalised coordinates, Adam. Deterministic: weights and batch order come
    from ``torch.Generator().manual_seed(seed)``; the global RNGs are not touched.
    """
    if epochs < 1:
        raise ValueError(f"epochs must be >= 1, got {epochs}")
    wins = torch.from_numpy(_windows_of(clips, window))  # (N, D, W)
    gen = torch.Generator().manual_seed(seed)
    model = FGDEncoder(wins.shape[1], window, hidden=hidden, generator=gen)
    model.mean.copy_(wins.mean(dim=(0, 2)))
    model.std.copy_(wins.std(dim=(0, 2)).clamp_min(FGD_STD_FLOOR_CM))
    x_all = model.normalise(wins)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    model.train()
    with one_torch_thread():
        _fit(model, opt, x_all, epochs, batch_size, gen)
    return model.eval()


def _fit(
    model: FGDEncoder, opt: torch.optim.Optimizer, x_all: torch.Tensor, epochs: int, batch_size: int, gen: torch.Generator
) -> None:
    for _ in range(epochs):
        perm = torch.randperm(len(x_all), generator=gen)
        for i in range(0, len(perm), batch_size):
            x = x_all[perm[i : i + batch_size]]
            recon, _ = model(x)
            loss = nn.functional.mse_loss(recon, x)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()


def frechet_distance(feat1: np.ndarray, feat2: np.ndarray) -> float:
    """Frechet distance between Gaussians fitted to features (N1, D) and (N2, D):
    |mu1 - mu2|^2 + Tr(S1 + S2 - 2 (S1 S2)^(1/2)), S the sample covariances (N-1 normalised).

    The matrix square root is ``scipy.linalg.sqrtm``; its tiny imaginary parts (round-off on
    near-singular covariances) are dropped. If the root is not finite or has imaginary parts above
    1e-3 of its real diagonal scale, it is recomputed with 1e-6 * I added to both covariances;
    if that still fails, ValueError.
    """
    f1 = np.asarray(feat1, dtype=np.float64)
    f2 = np.asarray(feat2, dtype=np.float64)
    if f1.ndim != 2 or f2.ndim != 2 or f1.shape[1] != f2.shape[1]:
        raise ValueError(f"features must be (N1, D) and (N2, D), got {f1.shape} and {f2.shape}")
    if len(f1) < 2 or len(f2) < 2:
        raise ValueError(f"need at least 2 feature vectors per set, got {len(f1)} and {len(f2)}")
    mu1, mu2 = f1.mean(0), f2.mean(0)
    s1, s2 = np.atleast_2d(np.cov(f1, rowvar=False)), np.atleast_2d(np.cov(f2, rowvar=False))

    def root(a, b):
        r = scipy.linalg.sqrtm(a @ b)
        if not np.isfinite(r).all():
            return None
        scale = max(np.abs(np.diagonal(r).real).max(), 1e-12)
        if np.iscomplexobj(r) and np.abs(r.imag).max() > 1e-3 * scale:
            return None
        return np.real(r)

    covmean = root(s1, s2)
    if covmean is None:
        eye = 1e-6 * np.eye(len(s1))
        covmean = root(s1 + eye, s2 + eye)
        if covmean is None:
            raise ValueError("matrix square root of the covariance product failed (not finite or complex)")
    diff = mu1 - mu2
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * np.trace(covmean))


def fgd(encoder: FGDEncoder, gen_clips: Sequence[np.ndarray], nat_clips: Sequence[np.ndarray]) -> float:
    """FGD between generated and natural clips, lists of (T_i, J', 3) hip-centric upper-body
    positions (cm, 20 fps), over all their windows (stride window // 2). Lower is better."""
    return frechet_distance(encoder.features(gen_clips), encoder.features(nat_clips))
