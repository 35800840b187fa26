"""The registry of policy kinds: a policy by name (`make_policy`), scripted or a trained checkpoint."""

from __future__ import annotations

from pathlib import Path

POLICY_KINDS = ("scripted", "haf:RUN", "flow:RUN", "act:RUN")


def check_steer(policy: str, steer: str | None) -> None:
    if steer is None:
        return
    if not policy.startswith(("haf:", "flow:")):
        raise ValueError(f"--steer steers a flow or HAF VLA (haf:RUN or flow:RUN), not {policy!r}")
    if not Path(steer).exists():
        raise FileNotFoundError(f"--steer {steer}: no steering run there")


def make_policy(name: str, seed: int, noise: float = 0.0, latency: str | float = "none",
                steer: str | None = None, execute: int = 40, samples: int = 1, coherent: int = 0,
                stance_noise: float = 0.0, blind: bool = False, restep: bool = False, guidance: float = 1.0,
                guide: str | None = None, min_walk_speed: float = 0.0, gaze_noise: float = 0.0):
    """Policy by name: `scripted` (the privileged expert; `noise`, `stance_noise`, `restep` and
    `gaze_noise` are its)
    or `KIND:RUN` (a trained checkpoint folder; the kind is checked against the checkpoint's
    model), optionally steered by the agent of a `haf-drake steer` run; `blind`: a VLA sees a grey
    image instead of its camera's (for oracle-perception checkpoints); `guidance` w > 1: a flow VLA's
    samples follow classifier-free guidance on its image, on the action groups `guide` (None: all);
    `min_walk_speed` > 0: a VLA's slow walk commands are lifted to that speed (m/s)."""
    check_steer(name, steer)
    if (stance_noise or restep or gaze_noise) and name != "scripted":
        raise ValueError(f"stance noise, restep and gaze noise are settings of the scripted expert, not of {name!r}")
    if blind and not name.startswith(("flow:", "haf:")):
        raise ValueError(f"blind is a setting of a flow or HAF VLA (an oracle-perception one), not of {name!r}")
    if (guidance != 1.0 or guide is not None) and not name.startswith("flow:"):
        raise ValueError(f"guidance is a setting of a single-stage flow VLA, not of {name!r}")
    if min_walk_speed and not name.startswith(("flow:", "haf:", "act:")):
        raise ValueError(f"min_walk_speed is a setting of a VLA's closed loop, not of {name!r}")
    if blind and steer is not None:
        raise ValueError("blind: a steered policy plays the VLA as it was steered, with its camera")
    if name == "scripted":
        from .experts import ScriptedExpert

        return ScriptedExpert(noise=noise, seed=seed, stance_noise=stance_noise, restep=restep, gaze_noise=gaze_noise)
    kind, sep, run = name.partition(":")
    if sep and kind in ("haf", "flow", "act") and run:
        from policies.runtime import check_samples

        check_samples(samples, coherent)          # a coherent subset needs samples > 1: checked once, here
        if not Path(run).exists():
            raise FileNotFoundError(f"policy {name!r}: no run folder or checkpoint at {run}")
        from .vla_policy import check_checkpoint

        check_checkpoint(run, kind, execute)
        if steer is not None:
            from .steered import load_steered_policy

            if execute != 40:
                raise ValueError(f"--execute {execute}: a steered policy executes the 40 commands per chunk it "
                                 "was steered with")
            if samples != 1 or guidance != 1.0:
                raise ValueError(f"--samples {samples}, --guidance {guidance:g}: a steered policy plays the one "
                                 "unguided sample its noise decodes to")
            return load_steered_policy(run, steer, kind=kind, seed=seed, latency=latency)
        from .vla_policy import ChunkedVLAPolicy

        if samples != 1 and kind == "act":
            raise ValueError(f"--samples {samples}: an ACT model samples no noise (give 1)")
        return ChunkedVLAPolicy(run, kind=kind, latency=latency, seed=seed, execute=execute, samples=samples,
                                coherent=coherent, blind=blind, guidance=guidance, guide=guide,
                                min_walk_speed=min_walk_speed)
    raise ValueError(f"unknown policy {name!r}; valid: {', '.join(POLICY_KINDS)}")
