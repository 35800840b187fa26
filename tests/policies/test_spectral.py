"""DCT-II spectral space against scipy.fft; energy kept by truncation; codecs."""

import numpy as np
import pytest
import scipy.fft
import torch

from policies.steer.spectral import (
    DSRLCodec,
    SpectralCodec,
    SpectralStats,
    codec_from_dict,
    dct_truncate,
    idct_pad,
    kept_energy_fraction,
)

H, K, D = 100, 8, 25


def test_dct_matches_scipy():
    x = np.random.default_rng(0).normal(size=(H, D))
    ours = dct_truncate(torch.from_numpy(x), K).numpy()
    ref = scipy.fft.dct(x, axis=0, norm="ortho")[:K]
    assert np.allclose(ours, ref, atol=1e-10)
    # the trap: dct(x, n=K) truncates the input, not the output
    assert not np.allclose(scipy.fft.dct(x, n=K, axis=0, norm="ortho"), ref)
    back = idct_pad(torch.from_numpy(ref), H).numpy()
    assert np.allclose(back, scipy.fft.idct(ref, n=H, axis=0, norm="ortho"), atol=1e-10)


def test_full_dct_is_orthonormal_and_batched():
    x = torch.randn(3, H, D, dtype=torch.float64)
    assert torch.allclose(idct_pad(dct_truncate(x, H), H), x, atol=1e-10)
    assert dct_truncate(x, K).shape == (3, K, D)


def test_truncation_keeps_k_over_h_of_white_noise_energy():
    x = torch.randn(64, H, D, generator=torch.Generator().manual_seed(0))
    assert kept_energy_fraction(x, K) == pytest.approx(K / H, rel=0.05)


def test_noise_fill_restores_unit_energy_and_keeps_low_band():
    g = torch.Generator().manual_seed(0)
    c = torch.randn(32, K, D, generator=g)
    zero, noisy = idct_pad(c, H, "zero"), idct_pad(c, H, "noise", g)
    assert float(zero.pow(2).mean()) == pytest.approx(K / H, rel=0.1)
    assert float(noisy.pow(2).mean()) == pytest.approx(1.0, rel=0.05)
    assert torch.allclose(dct_truncate(noisy, K), c, atol=1e-5)


def test_spectral_codec_round_trip_with_stats():
    g = torch.Generator().manual_seed(1)
    noise = torch.randn(50, H, D, generator=g) * 2 + 0.5
    codec = SpectralCodec(H, D, K).with_stats(dct_truncate(noise, K))
    z = codec.encode(noise)
    assert z.shape == (50, K * D)
    assert torch.allclose(z.mean(0), torch.zeros(K * D), atol=1e-4)
    assert torch.allclose(z.std(0, unbiased=False), torch.ones(K * D), atol=1e-2)
    assert torch.allclose(codec.coefficients(codec.decode(z)), dct_truncate(noise, K),
                          atol=1e-4)
    again = codec_from_dict(codec.to_dict())
    assert torch.allclose(again.decode(z), codec.decode(z), atol=1e-5)
    assert isinstance(SpectralStats.from_dict(codec.stats.to_dict()), SpectralStats)


def test_dsrl_is_the_dc_only_case():
    w = torch.randn(4, D)
    noise = DSRLCodec(H, D).decode(w)
    assert torch.allclose(noise, w[:, None].expand(-1, H, -1))
    c = dct_truncate(noise, K)
    assert torch.allclose(c[:, 0], np.sqrt(H) * w, atol=1e-4)
    assert torch.allclose(c[:, 1:], torch.zeros_like(c[:, 1:]), atol=1e-4)
    assert torch.allclose(DSRLCodec(H, D).encode(noise), w, atol=1e-6)
