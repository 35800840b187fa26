"""Training-image augmentation: shapes kept, reproducible from the generator, the shift moves
content, and image dropout greys the expected share of a batch."""

import pytest
import torch

from policies.augment import AugmentConfig, augment_images, drop_images


def batch(n=64):
    g = torch.Generator().manual_seed(0)
    return torch.randint(0, 256, (n, 12, 16, 3), generator=g, dtype=torch.uint8)


def test_augment_is_uint8_same_shape_and_replays_from_its_generator():
    x = batch()
    a = augment_images(x, AugmentConfig(), torch.Generator().manual_seed(3))
    b = augment_images(x, AugmentConfig(), torch.Generator().manual_seed(3))
    assert a.dtype == torch.uint8 and a.shape == x.shape
    assert torch.equal(a, b) and not torch.equal(a, x)
    with pytest.raises(TypeError, match="uint8"):
        augment_images(x.float(), AugmentConfig(), torch.Generator())


def test_a_shift_alone_moves_pixels_without_changing_them():
    x = batch(8)
    a = augment_images(x, AugmentConfig(shift_px=2, brightness=0.0, contrast=0.0), torch.Generator().manual_seed(1))
    inner = x[:, 2:-2, 2:-2]                          # inside the border, every shift keeps these pixels
    for i in range(len(x)):
        found = any(torch.equal(a[i, 2 + dy:10 + dy, 2 + dx:14 + dx], inner[i])
                    for dy in range(-2, 3) for dx in range(-2, 3))
        assert found


def test_image_dropout_greys_about_its_rate_and_keeps_the_rest():
    x = batch(400)
    assert torch.equal(drop_images(x, 0.0, torch.Generator().manual_seed(0)), x)
    assert torch.all(drop_images(x, 1.0, torch.Generator().manual_seed(0)) == 128)
    d = drop_images(x, 0.5, torch.Generator().manual_seed(0))
    grey = (d == 128).flatten(1).all(dim=1)
    assert 150 < int(grey.sum()) < 250
    assert torch.equal(d[~grey], x[~grey])
    assert torch.equal(d, drop_images(x, 0.5, torch.Generator().manual_seed(0)))
