"""HAF-Steer against the simulator (paper section 4): the frozen VLA drives Talos through the
whole-body controller while a small SAC agent picks each chunk's initial noise.

The policy it trains is :class:`haf_drake.agents.steered.SteeredVLAPolicy`; the offline
buffer comes from :func:`policies.steer.steering.offline_episodes` (the demonstrations cut at
the closed loop's decision points, eq. 6) and its diagnostics from :mod:`policies.steer.diagnostics`.

* :func:`steer`: ``haf-drake steer``. BC initialisation (eq. 7) on the offline buffer, then one
  simulated episode after another: one RL step is one executed chunk, the sparse terminal reward
  is 1 when the episode reaches all three milestones, a fall terminates. After each episode,
  ``utd`` mixed offline-online SAC updates (eq. 8) per new transition; the run folder is
  checkpointed, so an interrupted run resumes after its last finished episode.

Methods: ``haf-steer`` (K = 8 DCT coefficients per dimension), ``dsrl`` (one D-dimensional
noise vector repeated over the horizon, same BC + mixed SAC pipeline, so the comparison isolates
the noise parametrisation) and ``noise-bc`` (the BC-initialised spectral actor, no online SAC).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from policies.atomic import write_atomic

from ..agents.steered import SteeredVLAPolicy, load_vla
from .recipe import Recipe

METHODS = ("haf-steer", "dsrl", "noise-bc")
ONLINE_METHODS = ("haf-steer", "dsrl")          # the methods that run online episodes after BC
STATE_FILE, EPISODES_FILE = "online_state.pt", "episodes.jsonl"
ONLINE_SEED0 = 1000            # online episodes use seeds 1000, 1001, ... (evaluation: 0-999)
ONLINE_CAPACITY = 20_000       # online transitions kept (about 1000 episodes of 20 chunks)
RECIPE_DEFAULTS = {"bc_holdout": 0}     # what runs that did not record a setting used


def _make_codec(method: str, horizon: int, action_dim: int, k: int, fill: str):
    from policies.steer.spectral import DSRLCodec, SpectralCodec

    return DSRLCodec(horizon, action_dim) if method == "dsrl" else SpectralCodec(horizon, action_dim, k, fill=fill)


def demo_recipe(roots, bc_steps: int, bc_holdout: int) -> dict:
    """The settings of a steer run's offline buffer and BC phase that a resumed or reused run
    must share (checked by `check_recipe`)."""
    return {"demonstrations": [str(r) for r in roots], "bc_steps": bc_steps, "bc_holdout": bc_holdout}


def run_settings(method: str, *, utd: int, seed: int, refine_iters: int, k: int, fill: str) -> dict:
    """The command's other settings that a resumed steer run must have been made with: SAC's
    seed, the flow-reversal refinement, the spectral codec's K and fill, and (for the online
    methods) the update-to-data ratio."""
    return {"seed": seed, "refine_iters": refine_iters, **({"k": k, "fill": fill} if method != "dsrl" else {}),
            **({"utd": utd} if method in ONLINE_METHODS else {})}


def made_settings(meta: dict) -> dict:
    """`run_settings` as a steer run recorded them (SAC config, codec, meta)."""
    codec, sac = meta["codec"], meta["sac_config"]
    return {"seed": sac["seed"], "utd": sac["utd"], "refine_iters": meta.get("refine_iters", 0),
            **({"k": codec["k"], "fill": codec["fill"]} if codec["kind"] == "spectral" else {})}


def check_recipe(meta: dict, expect: dict, run: Path) -> None:
    """Refuse to resume (or reuse) a steer run made with other settings. Runs from before a
    setting was recorded had its default (`RECIPE_DEFAULTS`), and read one demonstration folder
    (which one was not recorded); demonstration folders compare as resolved paths."""
    if "demonstrations" not in meta and len(expect.get("demonstrations", ())) == 1:
        expect = {k: v for k, v in expect.items() if k != "demonstrations"}
    recipe = Recipe(expect, defaults=RECIPE_DEFAULTS, paths=("demonstrations",))
    diff = recipe.compare(recipe.read(meta))
    if diff is not None:
        made = "demonstrations=one unrecorded folder" if diff.key == "demonstrations" and diff.made is None else diff
        raise ValueError(f"steer run {run} was made with {made}, this command asks for {diff.asked!r}; "
                         "use another --out or --restart")


def steer(vla_run: str, method: str, task: str, out: str | Path, *, data: str | Path | list | None = None,
          ood: bool = False, episodes: int = 20, robot: str = "talos", k: int = 8, fill: str = "zero",
          bc_steps: int = 2000, bc_holdout: int = 0, utd: int = 20, seed: int = 0, duration: float | None = None,
          refine_iters: int = 0, restart: bool = False, progress: bool = True) -> dict:
    """Train a steering agent for `task` against the simulator; returns the run summary.
    `data`: one or more folders of the task's demonstrations (default ``data/TASK``).
    `bc_holdout`: demonstrations held out of the offline buffer to early-stop BC on (0: none,
    `bc_steps` BC steps as in the paper)."""
    import torch
    from tqdm import tqdm

    from policies import checkpoint as ckpt
    from policies.demo_dataset import DemoDataset
    from policies.lerobot import read_json
    from policies.steer.diagnostics import demo_round_trip, held_out_chunk_error
    from policies.steer.sac import ReplayBuffer, SACConfig, SpectralSAC, episode_transitions
    from policies.steer.steering import (
        build_offline_buffer,
        feature_dim,
        freeze,
        hold_out,
        load_steer_run,
        offline_episodes,
        save_steer_run,
        steer_meta,
        vla_fingerprint,
    )

    from ..tasks.rollout import run_task_episode
    from ..tasks.specs import load_task
    from .report import write_jsonl

    if method not in METHODS:
        raise ValueError(f"unknown steering method {method!r}; valid: {', '.join(METHODS)}")
    load_task(task)
    lp, spec = load_vla(vla_run, robot, seed)
    if lp.kind not in ("flow", "haf"):
        raise ValueError(f"{vla_run} holds a {lp.kind!r} model; steering needs a flow or HAF VLA")
    vla = freeze(lp.model)
    fingerprint = vla_fingerprint(vla)
    out = Path(out)
    roots = [Path(d) for d in ([data] if isinstance(data, (str, Path)) else data or [Path("data") / task])]
    expect = {"method": method, "task": task, "ood": ood, "vla_fingerprint": fingerprint,
              **demo_recipe(roots, bc_steps, bc_holdout)}
    online_episodes = episodes if method in ONLINE_METHODS else 0

    resumed = (out / STATE_FILE).exists() and not restart
    if resumed:
        agent, codec, meta = load_steer_run(out, vla, robot=spec.name)
        check_recipe({**meta, **made_settings(meta)},
                     {**expect, **run_settings(method, utd=utd, seed=seed, refine_iters=refine_iters, k=k, fill=fill)},
                     out)
        state = torch.load(out / STATE_FILE, weights_only=False)
        agent.load_full_state_dict(state)   # its weights: the weights file may be an episode ahead of the state
        online, offline = ReplayBuffer.from_state_dict(state["online"]), ReplayBuffer.from_state_dict(state["offline"])
        done_eps, bc_loss = state["episodes_done"], state["bc_loss"]
        round_trip, early_stopping = meta.get("round_trip"), meta.get("bc_early_stopping")
    else:
        codec = _make_codec(method, lp.horizon, lp.layout.dim, k, fill)      # a K beyond H: refused now
        for root in roots:
            if not root.exists():
                raise FileNotFoundError(f"no demonstrations for {task} at {root} (run `haf-drake collect --task "
                                        f"{task} --episodes 10 --out {root}`, or pass --data)")
            held = read_json(root / "meta" / "info.json").get("haf_task")
            if held != task:
                raise ValueError(f"{root} holds demonstrations of {held!r}, not {task!r}")
        ds = DemoDataset(roots, horizon=lp.horizon, state_features=list(ckpt.state_features(lp.meta)))
        if not 0 <= bc_holdout < len(ds.episodes):
            raise ValueError(f"--bc-holdout {bc_holdout}: needs 0 <= N < {len(ds.episodes)} (the demonstrations)")
        demos = list(offline_episodes(ds, lp.normalizer))
        offline, codec, _ = build_offline_buffer(vla, demos, codec, refine_iters=refine_iters)
        round_trip = demo_round_trip(vla, demos, codec, refine_iters=refine_iters)
        cfg = SACConfig(utd=utd, seed=seed)
        agent = SpectralSAC(feature_dim(vla), codec.latent_dim, 3.0, cfg)
        early = None
        if bc_holdout:
            offline, holdout, held = hold_out(offline, demos, bc_holdout, seed)
            early = agent.bc_pretrain_early_stopped(offline, holdout, bc_steps)
            bc = early.pop("losses")
            early["chunk_error"] = held_out_chunk_error(vla, agent, codec, held, lp.num_steps)
        else:
            bc = agent.bc_pretrain(offline, bc_steps)
        kept = bc[:early["best_step"]] if early else bc       # the BC loss of the actor that is kept
        bc_loss = float(np.mean(kept[-50:])) if kept else float("nan")
        early_stopping = None if early is None else {"held_out_demonstrations": bc_holdout, **early}
        online = ReplayBuffer(feature_dim(vla), codec.latent_dim, capacity=ONLINE_CAPACITY)
        done_eps = []
        out.mkdir(parents=True, exist_ok=True)
    meta = {**steer_meta(vla, lp.meta, method, codec), "robot": spec.name, "task": task, "ood": ood,
            "vla_run": str(vla_run), "online_episodes_planned": online_episodes, "bc_steps": bc_steps,
            "refine_iters": refine_iters, "demonstrations": expect["demonstrations"], "bc_holdout": bc_holdout,
            "bc_early_stopping": early_stopping,
            "offline_transitions": len(offline), "bc_loss": bc_loss, "round_trip": round_trip}

    def checkpoint():
        """The state file is the commit point: weights and meta go first (a state always has them),
        episodes.jsonl after; a resumed run rewrites both from its state."""
        save_steer_run(out, agent, codec, meta)
        state = {**agent.full_state_dict(), "online": online.state_dict(), "offline": offline.state_dict(),
                 "episodes_done": done_eps, "bc_loss": bc_loss}
        write_atomic(out / STATE_FILE, lambda tmp: torch.save(state, tmp))
        write_jsonl(out / EPISODES_FILE, done_eps)

    checkpoint()
    writer = _tb_writer(out)
    bar = tqdm(total=online_episodes, initial=len(done_eps), desc=f"steer {method} {task}", disable=not progress)
    try:
        while len(done_eps) < online_episodes:
            i = len(done_eps)
            ep_seed = ONLINE_SEED0 + i
            lp.generator.manual_seed(ep_seed)
            pol = SteeredVLAPolicy(vla_run, agent, codec, deterministic=False, seed=ep_seed, policy=lp)
            t0 = time.perf_counter()
            res = run_task_episode(task, ep_seed, pol, ood=ood, robot=robot, duration=duration)
            s = res.summary
            ok = s.success
            xs = np.asarray(pol.features, np.float32)
            zs = np.asarray(pol.latents, np.float32)
            sac = {}
            if len(zs):
                # No image is rendered after the last chunk: its own features stand in for x'
                # (what follows a success or a fall is cut by done; a timeout bootstraps from it).
                tr = episode_transitions(np.concatenate([xs, xs[-1:]]), zs, ok, terminated=ok or s.fell)
                online.add_batch(tr["obs"], tr["action"], tr["reward"], tr["next_obs"], tr["done"])
                for _ in range(len(zs)):
                    sac = agent.train_step(offline, online)
            row = {"episode": i, "seed": ep_seed, "score": s.score, "success": ok, "fell": s.fell,
                   "milestones": s.milestones, "decisions": len(zs), "duration_s": s.duration_s,
                   "wall_time_s": time.perf_counter() - t0, "updates": agent.updates,
                   **pol.episode_stats(), **{f"sac_{k}": v for k, v in sac.items()}}
            done_eps.append(row)
            if writer is not None:
                for key in ("score", "success", "fell", "jerk_rms", *(f"sac_{k}" for k in sac)):
                    if row.get(key) is not None:
                        writer.add_scalar(f"episode/{key}", float(row[key]), i)
                writer.flush()
            checkpoint()
            bar.update(1)
            bar.set_postfix(score=f"{s.score:.0f}", success=sum(r["success"] for r in done_eps))
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    return steer_summary(out)


def steer_summary(out: str | Path) -> dict:
    """The summary of a steering run, read from its ``steer.json`` and ``episodes.jsonl``
    (so that a finished run can be reported without its weights or replay state)."""
    from policies.steer.steering import STEER_META

    from .report import mean_of

    out = Path(out)
    meta = json.loads((out / STEER_META).read_text())
    done = [json.loads(line) for line in (out / EPISODES_FILE).read_text().splitlines() if line.strip()]
    return {**{k: meta[k] for k in ("method", "task", "ood", "vla_run", "offline_transitions", "bc_loss",
                                    "round_trip")},
            "demonstrations": meta.get("demonstrations"), "bc_holdout": meta.get("bc_holdout", 0),
            **_early_stopping_summary(meta.get("bc_early_stopping")),
            "out": str(out), "online_episodes": len(done),
            "online_successes": int(sum(r["success"] for r in done)),
            "online_falls": int(sum(r["fell"] for r in done)),
            "updates": done[-1]["updates"] if done else 0,
            "jerk_rms_mean": mean_of([r.get("jerk_rms") for r in done])}


def _early_stopping_summary(early: dict | None) -> dict:
    """BC early stopping in a run summary: the chosen step, the held-out BC loss at the start,
    there and at the end, and the held-out chunk errors."""
    if not early:
        return {}
    curve = early["holdout"]
    return {"bc_best_step": early["best_step"], "bc_chunk_error": early.get("chunk_error"),
            "bc_holdout_loss": {"start": curve[0][1], "best": early["best_holdout_loss"], "end": curve[-1][1]}}


def _tb_writer(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:   # tensorboard not installed: episodes.jsonl still has everything
        return None
    return SummaryWriter(str(out / "tb"))


