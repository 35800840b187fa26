"""HAF-Steer against the simulator (paper section 4): the frozen VLA drives Talos through the
whole-body controller while a small SAC agent picks each chunk's initial noise.

* :class:`SteeredVLAPolicy`: the receding-horizon VLA policy whose chunks start from steered
  noise: features x -> actor z -> codec decode (eq. 9) -> the VLA's (stage-3) noise.
* :func:`offline_episodes`: the demonstrations cut at the decision points the closed loop uses
  (every 40 commands), with their demonstrated H-step chunks, for the offline buffer (eq. 6).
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

from .vla_policy import ChunkedVLAPolicy

METHODS = ("haf-steer", "dsrl", "noise-bc")
ONLINE_METHODS = ("haf-steer", "dsrl")          # the methods that run online episodes after BC
STATE_FILE, EPISODES_FILE = "online_state.pt", "episodes.jsonl"
ONLINE_SEED0 = 1000            # online episodes use seeds 1000, 1001, ... (evaluation: 0-999)
ONLINE_CAPACITY = 20_000       # online transitions kept (about 1000 episodes of 20 chunks)
RECIPE_DEFAULTS = {"bc_holdout": 0}     # what runs that did not record a setting used


class SteeredVLAPolicy(ChunkedVLAPolicy):
    """A ChunkedVLAPolicy whose every chunk is sampled from the agent's decoded noise
    (:class:`policies.steer.steering.SteeredPolicy`, the prefix encoded once per chunk); the
    decisions (features, latent) are kept for the replay buffer."""

    def __init__(self, run: str, agent, codec, *, deterministic: bool, seed: int = 0,
                 latency: str | float = "none", policy=None, kind: str | None = None):
        super().__init__(run, kind=kind, latency=latency, seed=seed, policy=policy)
        self.agent, self.codec, self.deterministic = agent, codec, deterministic
        self.steering = None

    def reset(self, inst, layout, robot) -> None:
        from policies.steer.steering import SteeredPolicy

        super().reset(inst, layout, robot)
        if self.steering is None:
            self.steering = SteeredPolicy(self.policy.model, self.agent, self.codec, num_steps=self.policy.num_steps)
            self.steering.generator = self.policy.generator     # the VLA's own sampling noise
        self.features: list[np.ndarray] = []
        self.latents: list[np.ndarray] = []

    def predict(self, obs) -> tuple[np.ndarray, float]:
        t0 = time.perf_counter()
        out = self.steering.act(self.policy.observation(obs.image, self.model_state(obs), obs.instruction),
                                self.deterministic)
        chunk = self.policy.to_robot_units(out["actions"])
        self.features.append(out["features"][0].numpy())
        self.latents.append(out["z"][0].numpy())
        return chunk, time.perf_counter() - t0


def offline_episodes(dataset, normalizer, execute: int = 40):
    """Each demonstration as {"obs": decision-point observations plus the last frame,
    "actions": (T, H, D) normalized demonstrated chunks, "success"}."""
    for ep, row in enumerate(dataset.episodes):
        arr = dataset.episode_arrays(ep)
        n = len(arr["action"])
        ticks = list(range(0, n, execute))
        state = normalizer.normalize("state", arr["state"].astype(np.float32))
        obs = [{"image": arr["frames"][t], "state": state[t], "instruction": arr["instruction"]}
               for t in ticks + [n - 1]]
        chunks = np.stack([dataset.chunk(ep, t)[0] for t in ticks]).astype(np.float32)
        yield {"obs": obs, "actions": normalizer.normalize("actions", chunks),
               "success": bool(row.get("success", True))}


def demo_round_trip(vla, demos: list[dict], codec, max_chunks: int = 32, refine_iters: int = 0) -> dict:
    """Flow reversal checked on demonstrated chunks (normalized units): invert with the sampler's
    step count, regenerate from that noise ("inversion"), and from the noise after the codec
    ("codec": DCT truncation to K coefficients, or DSRL's repeat)."""
    import torch

    from policies.flow import euler_integrate
    from policies.steer.inversion import round_trip, velocity_fn_for

    obs, chunks = [], []
    for d in demos:
        for o, a in zip(d["obs"][:-1], d["actions"]):
            obs.append(o)
            chunks.append(a)
    obs, chunks = obs[:max_chunks], torch.as_tensor(np.stack(chunks[:max_chunks]))
    batch = _demo_batch(obs)
    fn = velocity_fn_for(vla, batch, chunks)
    steps = vla.config.num_steps
    plain = round_trip(fn, chunks, steps, refine_iters)
    coded = euler_integrate(fn, codec.decode(codec.encode(plain["noise"])), steps)
    result = {"chunks": len(obs), "inversion_rmse": plain["rmse"], "inversion_relative": plain["relative"],
              "codec_rmse": float((coded - chunks).pow(2).mean().sqrt()), "codec_relative": _relative(coded, chunks)}
    if codec.kind == "spectral":
        result.update(_fill_comparison(fn, plain["noise"], chunks, codec, coded, steps))
    return result


def _relative(x, ref) -> float:
    return float((x - ref).norm() / ref.norm().clamp_min(1e-12))


def _fill_comparison(fn, noise, chunks, codec, coded, steps: int) -> dict:
    """The two inverses of the K-coefficient truncation (zero padding, the paper; fresh Gaussian
    noise in the dropped coefficients): the chunks they regenerate, their error and their jerk
    (third difference RMS in normalized units per control step), and the noise energy kept.
    `coded` is the chunk already regenerated with the codec's own fill."""
    import torch

    from policies.flow import euler_integrate
    from policies.steer.spectral import idct_pad, kept_energy_fraction

    def jerk(a):
        return float(torch.diff(a, n=3, dim=-2).pow(2).mean().sqrt())

    fills = {"demonstrated": {"jerk": jerk(chunks)}}
    for fill in ("zero", "noise"):
        regen = coded if fill == codec.fill else euler_integrate(
            fn, idct_pad(codec.coefficients(noise), codec.horizon, fill, torch.Generator().manual_seed(0)), steps)
        fills[fill] = {"relative": _relative(regen, chunks), "jerk": jerk(regen)}
    return {"energy_kept": kept_energy_fraction(noise, codec.k), "energy_kept_white": codec.k / codec.horizon,
            "fills": fills}


def _load_vla(vla_run: str, robot: str, seed: int):
    """(LoadedPolicy, robot spec): the checkpoint, refused if made for another robot or layout."""
    from policies.checkpoint import read_meta
    from policies.layout import ActionLayout
    from policies.runtime import LoadedPolicy

    from .observation import proprio_names
    from .robots import controller_model, load_robot_spec

    read_meta(vla_run)                     # a missing or corrupt checkpoint: refused before the robot model loads
    spec = load_robot_spec(robot)
    lp = LoadedPolicy(vla_run, expect_layout=ActionLayout(spec.group_slices()), expect_robot=spec.name,
                      expect_state_dim=len(proprio_names(controller_model(spec))), seed=seed)
    return lp, spec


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
    for key, value in expect.items():
        made = meta.get(key, RECIPE_DEFAULTS.get(key))
        if key == "demonstrations":
            if made is None and len(value) == 1:
                continue
            same = made is not None and [Path(p).resolve() for p in made] == [Path(p).resolve() for p in value]
        else:
            same = made == value
        if not same:
            raise ValueError(f"steer run {run} was made with {key}="
                             f"{'one unrecorded folder' if made is None and key == 'demonstrations' else repr(made)}, "
                             f"this command asks for {value!r}; use another --out or --restart")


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
    from policies.steer.sac import ReplayBuffer, SACConfig, SpectralSAC, episode_transitions
    from policies.steer.steering import (
        build_offline_buffer,
        feature_dim,
        freeze,
        load_steer_run,
        save_steer_run,
        steer_meta,
        vla_fingerprint,
    )

    from .dataset import read_json
    from .episodes import success
    from .report import write_jsonl
    from .rollout import run_task_episode
    from .tasks import load_task

    if method not in METHODS:
        raise ValueError(f"unknown steering method {method!r}; valid: {', '.join(METHODS)}")
    load_task(task)
    lp, spec = _load_vla(vla_run, robot, seed)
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
        if "agent" in state:                # the weights file may be an episode ahead of the state
            agent.load_state_dict(state["agent"])
        agent.actor_opt.load_state_dict(state["actor_opt"])
        agent.critic_opt.load_state_dict(state["critic_opt"])
        agent.alpha_opt.load_state_dict(state["alpha_opt"])
        agent.critic_target.load_state_dict(state["critic_target"])
        agent.updates, agent.rng = state["updates"], state["rng"]
        agent.generator.set_state(state["generator"])
        online, offline = _restore_buffer(state["online"]), _restore_buffer(state["offline"])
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
            offline, holdout, held = _hold_out(offline, demos, bc_holdout, seed)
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
        torch.save({"agent": agent.state_dict(), "actor_opt": agent.actor_opt.state_dict(),
                    "critic_opt": agent.critic_opt.state_dict(),
                    "alpha_opt": agent.alpha_opt.state_dict(), "critic_target": agent.critic_target.state_dict(),
                    "updates": agent.updates, "rng": agent.rng, "generator": agent.generator.get_state(),
                    "online": _buffer_state(online), "offline": _buffer_state(offline),
                    "episodes_done": done_eps, "bc_loss": bc_loss}, out / (STATE_FILE + ".tmp"))
        (out / (STATE_FILE + ".tmp")).replace(out / STATE_FILE)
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
            ok = success(s)
            xs = np.asarray(pol.features, np.float32)
            zs = np.asarray(pol.latents, np.float32)
            sac = {}
            if len(zs):
                # No image is rendered after the last chunk: its own features stand in for x'
                # (what follows a success or a fall is cut by done; a timeout bootstraps from it).
                tr = episode_transitions(np.concatenate([xs, xs[-1:]]), zs, ok, terminated=ok or s["fell"])
                online.add_batch(tr["obs"], tr["action"], tr["reward"], tr["next_obs"], tr["done"])
                for _ in range(len(zs)):
                    sac = agent.train_step(offline, online)
            row = {"episode": i, "seed": ep_seed, "score": s["score"], "success": ok, "fell": s["fell"],
                   "milestones": s["milestones"], "decisions": len(zs), "duration_s": s["duration_s"],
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
            bar.set_postfix(score=f"{s['score']:.0f}", success=sum(r["success"] for r in done_eps))
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    return steer_summary(out)


def _hold_out(offline, demos: list[dict], n: int, seed: int):
    """(training buffer, held-out buffer, held-out demonstrations): `n` demonstrations drawn
    with `seed`; `offline` holds the transitions of all `demos`, in order."""
    starts = np.cumsum([0, *(len(d["actions"]) for d in demos)])
    held = sorted(np.random.default_rng(seed).choice(len(demos), n, replace=False).tolist())
    kept = [e for e in range(len(demos)) if e not in held]

    def rows(episodes):
        return [i for e in episodes for i in range(starts[e], starts[e + 1])]
    return offline.subset(rows(kept)), offline.subset(rows(held)), [demos[e] for e in held]


def held_out_chunk_error(vla, agent, codec, demos: list[dict], num_steps: int | None = None) -> dict:
    """How close chunks come to the demonstrated ones at held-out demonstrations' decision points
    (relative error, normalized units): the deterministic steered actor's, and the base model's
    from fresh Gaussian noise."""
    import torch

    from policies.steer.steering import SteeredPolicy

    steered = SteeredPolicy(vla, agent, codec, num_steps=num_steps)
    generator = torch.Generator().manual_seed(0)
    chunks: dict[str, list] = {"steered": [], "base": [], "demonstrated": []}
    with torch.no_grad():
        for d in demos:
            batch = _demo_batch(d["obs"][:-1])
            chunks["steered"].append(steered.act(batch, deterministic=True)["actions"])
            chunks["base"].append(vla.sample_actions(batch, num_steps=num_steps, generator=generator))
            chunks["demonstrated"].append(torch.as_tensor(d["actions"]))
    ref = torch.cat(chunks.pop("demonstrated"))
    return {"chunks": len(ref), **{k: _relative(torch.cat(v), ref) for k, v in chunks.items()}}


def _demo_batch(obs: list[dict]) -> dict:
    return {"image": np.stack([o["image"] for o in obs]), "state": np.stack([o["state"] for o in obs]),
            "instruction": [o["instruction"] for o in obs]}


def steer_summary(out: str | Path) -> dict:
    """The summary of a steering run, read from its ``steer.json`` and ``episodes.jsonl``
    (so that a finished run can be reported without its weights or replay state)."""
    from policies.steer.steering import STEER_META

    from .episodes import mean_of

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


def _buffer_state(buf) -> dict:
    """A replay buffer's filled part, for the checkpoint."""
    n = len(buf)
    return {"capacity": buf.capacity, "ptr": buf.ptr, "data": {k: v[:n].copy() for k, v in buf.data.items()}}


def _restore_buffer(state: dict):
    from policies.steer.sac import ReplayBuffer

    data = state["data"]
    buf = ReplayBuffer(data["obs"].shape[1], data["action"].shape[1], state["capacity"])
    n = len(data["reward"])
    for k, v in data.items():
        buf.data[k][:n] = v
    buf.size, buf.ptr = n, state["ptr"]
    return buf


def _tb_writer(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except Exception:   # tensorboard not installed: episodes.jsonl still has everything
        return None
    return SummaryWriter(str(out / "tb"))


def load_steered_policy(vla_run: str, steer_run: str, *, kind: str | None, seed: int,
                        latency: str | float = "none", robot: str = "talos") -> SteeredVLAPolicy:
    """The deterministic steered policy of a finished steering run, for evaluation."""
    from policies.steer.steering import load_steer_run

    lp, spec = _load_vla(vla_run, robot, seed)
    agent, codec, _ = load_steer_run(steer_run, lp.model, robot=spec.name)
    return SteeredVLAPolicy(vla_run, agent, codec, deterministic=True, seed=seed, latency=latency, policy=lp,
                            kind=kind)
