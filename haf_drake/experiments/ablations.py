"""Observation ablations for the open-loop probe: what does a model read?

Each decision point gets the head image, or the oracle numbers, of the decision point half
the list away (mostly another episode), or a uniform grey image; the rest of its observation
is its own. A model whose errors do not grow when its image is swapped does not take the
target's position from the image.
"""

from __future__ import annotations

import numpy as np

ABLATIONS = ("none", "image-swap", "image-grey", "oracle-swap")
ORACLE_DIMS = 6       # the oracle numbers are the last 6 of an oracle model's state


def check_ablation(how: str) -> str:
    if how not in ABLATIONS:
        raise ValueError(f"unknown ablation {how!r}; valid: {', '.join(ABLATIONS)}")
    return how


def ablate(obs: dict, how: str) -> dict:
    """A copy of a batch observation with its images or oracle numbers replaced (see module doc)."""
    obs = dict(obs)
    check_ablation(how)
    swap = np.roll(np.arange(len(obs["state"])), len(obs["state"]) // 2)
    if how == "image-swap":
        obs["image"] = obs["image"][swap]
    elif how == "image-grey":
        obs["image"] = np.full_like(obs["image"], 128)
    elif how == "oracle-swap":
        state = np.array(obs["state"], copy=True)
        state[:, -ORACLE_DIMS:] = state[swap, -ORACLE_DIMS:]
        obs["state"] = state
    return obs
