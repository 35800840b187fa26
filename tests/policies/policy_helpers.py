"""Helpers shared by the policy tests (importable: tests/policies is on sys.path)."""

import torch

from policies.bench import wake_gates

STATE_DIM = 6
HORIZON = 16


def make_obs(batch: int = 3, seed: int = 0, image_size: int = 32) -> dict:
    g = torch.Generator().manual_seed(seed)
    return {"image": torch.randint(0, 256, (batch, image_size, image_size, 3), generator=g,
                                   dtype=torch.uint8),
            "state": torch.randn(batch, STATE_DIM, generator=g),
            "instruction": ["pick up the red cube", "walk to the table", ""][:batch]
            + ["go"] * max(0, batch - 3)}


def make_batch(layout, batch: int = 3, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed + 100)
    b = make_obs(batch, seed)
    b["actions"] = torch.randn(batch, HORIZON, layout.dim, generator=g)
    mask = torch.ones(batch, HORIZON, dtype=torch.bool)
    mask[0, HORIZON // 2:] = False
    b["action_mask"] = mask
    return b


def wake_zero_init(model: torch.nn.Module, seed: int = 0, std: float = 0.2) -> None:
    """Give zero-initialised modulations / gates random values, so tests exercise every
    path (an untrained adaLN-Zero expert ignores its conditioning)."""
    wake_gates(model, seed, std)
