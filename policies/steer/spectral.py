"""Spectral latent space of the flow noise (paper eq. 5 and 9).

Orthonormal DCT-II along the time axis of an (H, D) noise chunk; keep the first K
coefficients. The inverse zero-pads the dropped coefficients (the paper) or fills them with
fresh standard Gaussian noise (so the base policy still sees unit-energy noise). With an
orthonormal transform white noise maps to white coefficients, so truncation keeps about K/H
of the noise energy. Matches ``scipy.fft.dct(x, axis=0, norm="ortho")[:K]`` and
``scipy.fft.idct(c, n=H, axis=0, norm="ortho")`` (note ``dct(x, n=K)`` would truncate the
INPUT instead).

DSRL's noise (one D-vector repeated over the horizon) is the DC-only case: K = 1 with
coefficient sqrt(H) * w.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Mapping

import numpy as np
import torch


@lru_cache(maxsize=16)
def _dct_matrix64(n: int) -> torch.Tensor:
    k = torch.arange(n, dtype=torch.float64)[:, None]
    i = torch.arange(n, dtype=torch.float64)[None, :]
    c = torch.cos(math.pi * (i + 0.5) * k / n) * math.sqrt(2.0 / n)
    c[0] /= math.sqrt(2.0)
    return c


def dct_matrix(n: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """Orthonormal DCT-II matrix C (n, n): coefficients = C @ x along time."""
    return _dct_matrix64(n).to(dtype=dtype, device=device)


def dct_truncate(x: torch.Tensor, k: int) -> torch.Tensor:
    """First k DCT-II coefficients along the time axis: (..., H, D) -> (..., k, D)."""
    c = dct_matrix(x.shape[-2], x.dtype, x.device)[:k]
    return c @ x


def idct_pad(coeffs: torch.Tensor, n: int, fill: str = "zero",
             generator: torch.Generator | None = None) -> torch.Tensor:
    """Inverse DCT of k coefficients to n time steps: (..., k, D) -> (..., n, D).

    fill: "zero" (dropped coefficients are 0, the paper) or "noise" (dropped coefficients
    drawn i.i.d. N(0, 1), i.e. white noise outside the kept subspace).
    """
    k = coeffs.shape[-2]
    basis = dct_matrix(n, coeffs.dtype, coeffs.device)
    x = basis[:k].T @ coeffs
    if fill == "noise" and k < n:
        rest = torch.randn((*coeffs.shape[:-2], n - k, coeffs.shape[-1]), generator=generator
                           ).to(coeffs)
        x = x + basis[k:].T @ rest
    elif fill != "zero" and fill != "noise":
        raise ValueError(f"fill must be 'zero' or 'noise', got {fill!r}")
    return x


def kept_energy_fraction(x: torch.Tensor, k: int) -> float:
    """||DCT_k(x)||^2 / ||x||^2 (about k / H for white noise)."""
    return float(dct_truncate(x, k).pow(2).sum() / x.pow(2).sum())


@dataclass(frozen=True)
class SpectralStats:
    """Per-coefficient statistics mu_c, sigma_c (K, D) over the demonstrations (eq. 5)."""

    mean: torch.Tensor
    std: torch.Tensor
    delta: float = 1e-3

    @classmethod
    def fit(cls, coeffs: torch.Tensor, delta: float = 1e-3) -> "SpectralStats":
        """coeffs (N, K, D)."""
        return cls(coeffs.mean(0), coeffs.std(0, unbiased=False), delta)

    def normalize(self, c: torch.Tensor) -> torch.Tensor:
        return (c - self.mean.to(c)) / (self.std.to(c) + self.delta)

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        return self.mean.to(z) + (self.std.to(z) + self.delta) * z

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean.tolist(), "std": self.std.tolist(), "delta": self.delta}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SpectralStats":
        return cls(torch.tensor(np.asarray(d["mean"]), dtype=torch.float32),
                   torch.tensor(np.asarray(d["std"]), dtype=torch.float32), float(d["delta"]))


class SpectralCodec:
    """z (B, K*D) normalized spectral action <-> noise (B, H, D) (eq. 5 / eq. 9).

    Args:
        horizon: H; action_dim: D; k: kept coefficients (8 in the paper).
        stats: coefficient statistics (identity statistics when None).
        fill: inverse fill, "zero" (paper) or "noise".
    """

    kind = "spectral"

    def __init__(self, horizon: int, action_dim: int, k: int = 8,
                 stats: SpectralStats | None = None, fill: str = "zero"):
        if not 1 <= k <= horizon:
            raise ValueError(f"k={k} kept DCT coefficients: needs 1 <= k <= H={horizon} (the chunk horizon)")
        self.horizon, self.action_dim, self.k, self.fill = horizon, action_dim, k, fill
        self.stats = stats or SpectralStats(torch.zeros(k, action_dim),
                                            torch.ones(k, action_dim), 0.0)

    @property
    def latent_dim(self) -> int:
        return self.k * self.action_dim

    def coefficients(self, noise: torch.Tensor) -> torch.Tensor:
        return dct_truncate(noise, self.k)

    def encode(self, noise: torch.Tensor) -> torch.Tensor:
        return self.stats.normalize(self.coefficients(noise)).flatten(1)

    def decode(self, z: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        c = self.stats.denormalize(z.view(-1, self.k, self.action_dim))
        return idct_pad(c, self.horizon, self.fill, generator)

    def with_stats(self, coeffs: torch.Tensor, delta: float = 1e-3) -> "SpectralCodec":
        return SpectralCodec(self.horizon, self.action_dim, self.k,
                             SpectralStats.fit(coeffs, delta), self.fill)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "horizon": self.horizon, "action_dim": self.action_dim,
                "k": self.k, "fill": self.fill, "stats": self.stats.to_dict()}


class DSRLCodec:
    """DSRL baseline: one D-dim noise vector w repeated over the horizon (DC-only)."""

    kind = "dsrl"

    def __init__(self, horizon: int, action_dim: int):
        self.horizon, self.action_dim = horizon, action_dim

    @property
    def latent_dim(self) -> int:
        return self.action_dim

    def encode(self, noise: torch.Tensor) -> torch.Tensor:
        """Least-squares projection onto repeated noise: the time mean (= c_0 / sqrt(H))."""
        return noise.mean(-2)

    def decode(self, w: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        return w.view(-1, 1, self.action_dim).expand(-1, self.horizon, -1).contiguous()

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "horizon": self.horizon, "action_dim": self.action_dim}


def codec_from_dict(d: Mapping[str, Any]):
    if d["kind"] == "dsrl":
        return DSRLCodec(d["horizon"], d["action_dim"])
    return SpectralCodec(d["horizon"], d["action_dim"], d["k"],
                         SpectralStats.from_dict(d["stats"]), d["fill"])
