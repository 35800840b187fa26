"""`haf-drake`: simulate, study and benchmark the whole-body stack from the command line."""

from __future__ import annotations

import argparse
import json
import logging
import sys
import traceback
from pathlib import Path

from controllers.base_goal import GOAL_NAMES, VELOCITY_NAMES
from controllers.qp_solvers import QP_SOLVERS

from .experiments import argtypes as t
from .experiments.ablations import ABLATIONS
from .experiments.executor import add_executor_args
from .experiments.report import print_rows, print_table, write_json
from .sim.robots import DEFAULT_ROBOT, ROBOTS

DEMO_RECORD = "out/demo.html"
# The learned demo: a committed checkpoint on a held-out seed it finishes (results/eval_*: its rate).
LEARNED_DEMO = {"policy": "flow:checkpoints/flow_gaze_hand_focus", "task": "basket_transfer", "seed": 103,
                "samples": 8}
USER_ERRORS = (ValueError, OSError, RuntimeError)   # a SpecError, CheckpointError, DatasetError, missing file ...


def _robot(p: argparse.ArgumentParser, default: str | None = DEFAULT_ROBOT, shown: str = DEFAULT_ROBOT) -> None:
    p.add_argument("--robot", default=default, choices=sorted(ROBOTS), metavar="NAME",
                   help=f"robot spec name (models/<robot>.yaml: {', '.join(sorted(ROBOTS))}); default: {shown}")


def _samples_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--samples", type=t.count, default=1, metavar="K",
                   help="flow and HAF VLAs: each chunk is the mean of K samples from independent noise (the "
                        "prefix encoded once); default: 1, a single sample as trained")


def _outputs(p: argparse.ArgumentParser, json_help: str | None = "write machine-readable results to PATH") -> None:
    """--json (when `json_help`) and --force."""
    if json_help:
        p.add_argument("--json", metavar="PATH", type=t.output_file, help=json_help)
    p.add_argument("--force", action="store_true",
                   help="write even where an output holds another kind of result (a --json of another "
                        "subcommand, an --out folder that is a dataset, training run or steer run)")


def _common(p: argparse.ArgumentParser, *, scenario: bool = False) -> None:
    if scenario:
        _robot(p, default=None, shown=f"the scenario's (its robot: field; {DEFAULT_ROBOT} for --task)")
    else:
        _robot(p)
    p.add_argument("--seed", type=t.seed, default=0,
                   help="seed of the start-posture jitter and of random commands; default: 0")
    _outputs(p)
    if scenario:
        p.add_argument("--scenario", default="stand",
                       help="scenario name (models/scenarios/NAME.yaml; another robot's: "
                            "models/scenarios/ROBOT/NAME.yaml) or a YAML path; default: stand")
        p.add_argument("--duration", type=t.positive, help="simulated seconds (default: the scenario's)")
        p.add_argument("--meshcat", action="store_true",
                       help="show the simulation live in Meshcat (localhost), in real time")
        p.add_argument("--record", metavar="HTML", type=t.output_file, help="save a standalone Meshcat replay to HTML")


def _qp_solver_arg(p: argparse.ArgumentParser, default: str | None) -> None:
    shown = default or "the scenario's (osqp unless its controller: section says)"
    p.add_argument("--qp-solver", choices=list(QP_SOLVERS), default=default, metavar="NAME",
                   help=f"solver of the whole-body QP ({', '.join(QP_SOLVERS)}); default: {shown}")


SEED_COLUMNS = ["seed", "fell", "fall_time_s", "distance_m", "steps", "velocity_tracking_rms", "yaw_tracking_rms",
                "foot_slip_max_m", "qp_failures", "mpc_failures", "rtf"]


TASK_COLUMNS = ["seed", "score", "milestones", "fell", "duration_s", "wall_time_s", "qp_failures"]


def _write(args, data: dict) -> None:
    """The result to --json, stamped with the subcommand that made it."""
    write_json(args.json, data, kind=args.command)


def cmd_sim_task(args) -> int:
    from .agents.registry import make_policy
    from .experiments.rollouts import RolloutConfig, rollout_worker

    seeds = args.seeds or [args.seed]
    # bad input fails before any simulation
    make_policy(args.policy, 0, latency=args.latency, steer=args.steer, samples=args.samples,
                coherent=args.coherent, guidance=args.guidance, guide=args.guide, min_walk_speed=args.min_walk_speed)
    runs = []
    for seed in seeds:
        cfg = RolloutConfig(args.task, seed, ood=args.ood, policy=args.policy, noise=args.noise,
                            robot=args.robot or DEFAULT_ROBOT, duration=args.duration, record_html=args.record,
                            steer=args.steer, latency=args.latency, qp_solver=args.qp_solver or "osqp",
                            samples=args.samples, coherent=args.coherent, guidance=args.guidance,
                            guide=args.guide, min_walk_speed=args.min_walk_speed)
        runs.append(rollout_worker(cfg))
    if len(runs) == 1:
        r = dict(runs[0])
        events = r.pop("expert_events", None)
        print_table(r, title=f"sim --task {args.task} ({args.policy}, seed {r['seed']}{', ood' if args.ood else ''})")
        if events:
            print_rows([{"t": t, "event": what, "details": json.dumps(d, default=float)} for t, what, d in events],
                       ["t", "event", "details"], title="expert timeline")
        _write(args, runs[0])
        return 0
    print_rows(runs, TASK_COLUMNS, title=f"sim --task {args.task}: {len(runs)} seeds")
    _write(args, {"task": args.task, "policy": args.policy, "runs": runs})
    return 0


TASK_ONLY = {"--policy": ("policy", "scripted"), "--ood": ("ood", False), "--noise": ("noise", 0.0),
             "--steer": ("steer", None), "--latency": ("latency", "none"),
             "--samples": ("samples", 1), "--coherent": ("coherent", 0),
             "--guidance": ("guidance", 1.0), "--guide": ("guide", None),
             "--min-walk-speed": ("min_walk_speed", 0.0)}      # option: (attribute, default)


def cmd_sim(args) -> int:
    from tqdm import tqdm

    from .sim.closed_loop import run_scenario
    from .sim.scenario import load_scenario

    if args.task:
        return cmd_sim_task(args)
    given = [opt for opt, (attr, default) in TASK_ONLY.items() if getattr(args, attr) != default]
    if given:
        raise ValueError(f"{', '.join(given)}: only with --task (a scenario is driven by its script)")
    scenario = load_scenario(args.scenario, args.robot)
    if args.seeds:
        runs = []
        for seed in tqdm(args.seeds, desc=f"{scenario.name} seeds"):
            r, _ = run_scenario(scenario, robot=args.robot, duration=args.duration, seed=seed,
                                qp_solver=args.qp_solver)
            runs.append(r.to_json())
        rows = [{**{k: r.get(k) for k in SEED_COLUMNS}, "qp_failures": r["qp"]["failures"],
                 "mpc_failures": r["mpc"]["failures"]} for r in runs]
        print_rows(rows, SEED_COLUMNS, title=f"sim {scenario.name}: {len(runs)} seeds")
        print(f"falls: {sum(r['fell'] for r in runs)} of {len(runs)}")
        _write(args, {"scenario": scenario.name, "robot": scenario.robot, "falls": sum(r["fell"] for r in runs),
                      "runs": runs})
        return 0
    results, _ = run_scenario(scenario, robot=args.robot, duration=args.duration, seed=args.seed,
                              meshcat=args.meshcat, record=args.record, progress=True, qp_solver=args.qp_solver)
    print_table(results.to_json(), title=f"sim {results.scenario} ({results.robot}, seed {args.seed})")
    _write(args, results.to_json())
    if args.meshcat:
        input("Simulation done; Meshcat stays up until you press Enter. ")
    return 0


def cmd_demo(args) -> int:
    if args.which == "upper_body":
        from .sim.closed_loop import run_scenario

        print("demo: Talos balancing on the whole-body QP while head, waist, arms, grippers move and it squats")
        results, _ = run_scenario("upper_body", robot=args.robot, seed=args.seed or 0, record=args.record,
                                  progress=True)
        print_table({k: getattr(results, k) for k in ("fell", "sim_time_s", "rtf", "qp", "tracking_rms",
                                                      "foot_slip_max_m")},
                    title="demo results")
    else:
        from .experiments.executor import limit_threads
        from .experiments.rollouts import RolloutConfig, rollout_worker

        d = LEARNED_DEMO
        print(f"demo: the learned vision policy {d['policy']} (head image, proprioception, instruction; "
              f"mean of {d['samples']} flow samples per chunk) on {d['task']}")
        limit_threads()            # one torch thread, as the evaluation's workers: the same rollout
        seed = d["seed"] if args.seed is None else args.seed
        results = rollout_worker(RolloutConfig(d["task"], seed, policy=d["policy"], samples=d["samples"],
                                               robot=args.robot, record_html=args.record))
        print_table({k: results.get(k) for k in ("task", "seed", "instruction", "score", "milestones", "fell",
                                                 "duration_s", "closest_grasp_m", "wall_time_s")},
                    title="demo results")
    _write(args, results)
    print(f"replay: open {Path(args.record).resolve()} in a browser")
    return 0


def cmd_pushes(args) -> int:
    from tqdm import tqdm

    from .experiments.pushes import largest_push

    rows = []
    for d in tqdm(args.directions, desc="push directions"):
        rows.append(largest_push(args.robot, d, duration=args.push_duration, high=args.max_force,
                                 resolution=args.resolution))
    print_rows(rows, ["direction", "duration_s", "largest_survived_N", "first_fall_N"],
               title=f"largest pelvis push survived ({args.robot}, {args.push_duration} s)")
    _write(args, {"robot": args.robot, "results": rows})
    return 0


def cmd_bench(args) -> int:
    from .bench import control as bench
    from .bench.control import print_qp, print_sim, print_wbc

    if args.what == "wbc":
        results = bench.bench_wbc(args.robot, ticks=args.ticks, solvers=args.qp_solver, rounds=args.rounds,
                                  tsid_python=args.tsid_python, tsid_script=args.tsid_script)
        print_wbc(results)
        _write(args, results)
        return 0
    elif args.what == "qp":
        results = bench.bench_qp(args.robot, duration=args.duration or 3.0)
        print_qp(results)
        _write(args, results)
        return 0
    elif args.what == "sim":
        results = bench.bench_sim(args.robot, duration=args.duration or 5.0, solvers=args.qp_solver)
        print_sim(results)
        _write(args, results)
        return 0
    elif args.what == "mpc":
        results = bench.bench_mpc(args.robot, duration=args.duration or 8.0)
        title = "locomotion MPC solve"
    elif args.what == "vla":
        from .bench.policy import bench_vla

        results = bench_vla(config=args.config, repeats=args.repeats, seed=args.seed)
        title = f"VLA latency per chunk ({args.config})"
    elif args.what == "steer":
        from .bench.policy import bench_steer

        results = bench_steer(config=args.config, repeats=args.repeats, seed=args.seed)
        title = f"HAF-Steer timings ({args.config})"
    else:  # argparse restricts choices; kept for clarity
        raise ValueError(f"unknown benchmark {args.what!r}")
    print_table(results, title=title)
    _write(args, results)
    return 0


def cmd_collect(args) -> int:
    from .experiments.collect import collect
    from .experiments.executor import resolve_backend

    summary = collect(args.task, args.episodes, args.out, robot=args.robot, noise=args.noise,
                      stance_noise=args.stance_noise, restep=args.restep, gaze_noise=args.gaze_noise,
                      keep_failed=args.keep_failed,
                      workers=args.workers,
                      backend=resolve_backend(args),
                      ray_address=args.ray_address, first_seed=args.first_seed, duration=args.duration,
                      qp_solver=args.qp_solver, allow_eval_seeds=args.allow_eval_seeds,
                      takeover=args.takeover, switch_window=args.switch_window, samples=args.samples)
    print_table(summary, title=f"collect {args.task}")
    _write(args, summary)
    return 0


def cmd_regenerate(args) -> int:
    from .experiments.collect import regenerate
    from .experiments.executor import resolve_backend

    summary = regenerate(args.src, args.out, workers=args.workers, backend=resolve_backend(args),
                         ray_address=args.ray_address, qp_solver=args.qp_solver)
    print_table(summary, title=f"regenerate {args.src} -> {args.out}")
    _write(args, summary)
    return 0 if not summary["lost"] else 1


def cmd_eval(args) -> int:
    from .experiments.evaluate import evaluate_to
    from .experiments.executor import resolve_backend

    result = evaluate_to(args.json, args.policy, args.tasks, args.seeds, ood=args.ood, robot=args.robot,
                         workers=args.workers, backend=resolve_backend(args), ray_address=args.ray_address,
                         steer=args.steer, latency=args.latency, qp_solver=args.qp_solver, execute=args.execute,
                         duration=args.duration, samples=args.samples, coherent=args.coherent, blind=args.blind,
                         guidance=args.guidance, guide=args.guide, min_walk_speed=args.min_walk_speed,
                         on_resume=lambda n, path: print(f"resuming: {n} finished rollouts in {path}"))
    rows = [{"task": t, **v, "success_ci95": "-".join(f"{x:.2f}" for x in v["success_ci95"] or []),
             "reach_follows": _follows(v.get("reach_compensation")), "reach_reads": _reads(v.get("reach_gaze"))}
            for t, v in result["tasks"].items()]
    rows.append({"task": "average", "score": result["average_score"]})
    steered = f" steered by {args.steer}" if args.steer else ""
    print_rows(rows, ["task", "score", "success", "rollouts", "success_ci95", "falls", "errors", "milestone_rates",
                      "duration_s", "closest_grasp_m", "jerk_rms", "reach_follows", "reach_reads"],
               title=f"eval {args.policy}{steered}{' (ood)' if args.ood else ''}: normalized milestone score, "
                     f"{len(args.seeds)} seeds")
    errors = [r["error"] for r in result["rollouts"] if "error" in r]
    if errors:
        print(f"haf-drake: {len(errors)} of {len(result['rollouts'])} rollouts failed, the first: {errors[0]}",
              file=sys.stderr)
    return 1 if errors and len(errors) == len(result["rollouts"]) else 0


def _follows(compensation: dict | None) -> str | None:
    """A task's reach compensation as `forward/left` slopes (1: the reach follows the item)."""
    if not compensation:
        return None
    return "/".join("-" if v is None else f"{v:.2f}" for v in (compensation["forward"], compensation["left"]))


def _reads(gaze: dict | None) -> str | None:
    """What a task's reaches go by: `item/pan` coefficients of the commanded hand's left offset
    on the item's (m/m) and on the head pan (m/rad)."""
    if not gaze:
        return None
    on = gaze["command_left_on"]
    return f"{on['item_left']:.2f}/{on['head_pan']:.2f}"


def _refuse_hand_space(*vlas: str) -> None:
    """Steering inverts joint-space demonstration chunks into noise: hand-space VLAs (a RUN or
    KIND:RUN) are refused."""
    from policies import checkpoint as ckpt

    for vla in vlas:
        run = vla.partition(":")[2] if ":" in vla else vla
        try:
            meta = ckpt.read_meta(run) if Path(run).exists() else {}
            space, base = ckpt.arm_space(meta), ckpt.base_space(meta)
        except (ckpt.CheckpointError, ValueError):
            continue                          # a corrupt checkpoint is reported where it is loaded
        if space == "hand":
            raise ValueError(f"{vla}: a hand-space VLA (train --arm-space hand) cannot be steered yet; its "
                             "offline buffer would need the demonstrations relabelled into hand space")
        if base == "goal":
            raise ValueError(f"{vla}: a goal-space VLA (train --base-space goal) cannot be steered yet; its "
                             "offline buffer would need the demonstrations relabelled into goal space")


def cmd_steer(args) -> int:
    """Train a steering agent on the simulator (resumable)."""
    from .experiments.steer_loop import steer

    _refuse_hand_space(args.vla)

    summary = steer(args.vla, args.method, args.task, args.out, data=args.data, ood=args.ood,
                    episodes=args.episodes, robot=args.robot, k=args.k, fill=args.fill, bc_steps=args.bc_steps,
                    bc_holdout=args.bc_holdout,
                    utd=args.utd, seed=args.seed, duration=args.duration, restart=args.restart,
                    refine_iters=args.refine_iters)
    print_table(summary, title=f"steer {args.method} on {args.task}{' (ood)' if args.ood else ''}")
    _write(args, summary)
    return 0


def cmd_figure7(args) -> int:
    """The paper's Figure 7 grid (resumable)."""
    from .experiments.executor import resolve_backend
    from .experiments.figure7 import DEFAULT_TASKS, METHOD_TITLES, run_figure7

    tasks = list(DEFAULT_TASKS) if args.tasks is None else args.tasks
    _refuse_hand_space(*args.vla)
    result = run_figure7(args.vla, tasks, args.out, methods=args.methods, seeds=args.seeds,
                         episodes=args.episodes, bc_steps=args.bc_steps, utd=args.utd, duration=args.duration,
                         data_root=args.data_root, workers=args.workers, backend=resolve_backend(args),
                         ray_address=args.ray_address,
                         report_only=args.report, dart=args.dart, bc_holdout=args.bc_holdout)
    if result["missing"]:
        print(f"not finished (rerun without --report to run them): {', '.join(result['missing'])}")
    rows = [{**r, "method": METHOD_TITLES[r["method"]], "setting": "OOD" if r["ood"] else "ID",
             "successes": f"{r['success']}/{r['rollouts']}"} for r in result["cells"]]
    print_rows(rows, ["backbone", "task", "setting", "method", "successes", "score", "falls", "online_episodes",
                      "jerk_rms"], title=f"Figure 7: successes out of {len(result['seeds'])} rollouts "
                                         f"(table: {args.out}/figure7.md, bars: {args.out}/figure7.png)")
    return 0


def _sac_args(p) -> None:
    p.add_argument("--bc-steps", type=t.natural, default=2000, help="behaviour-cloning steps (eq. 7); default: 2000")
    p.add_argument("--bc-holdout", type=t.natural, default=0, metavar="N",
                   help="hold N demonstrations out of the offline buffer and keep the BC actor that fits them "
                        "best (early stopping, checked every 50 steps); default: 0 (all --bc-steps, the paper)")
    p.add_argument("--utd", type=t.count, default=20, help="SAC updates per new transition; default: 20")


def _vla_args(p) -> None:
    _samples_arg(p)
    p.add_argument("--coherent", type=t.integer(0), default=0, metavar="M",
                   help="with --samples K: average only the M of the K samples that best continue the previous "
                        "chunk's unexecuted commands (backward coherence; 1 <= M < K); default: 0, all K")
    p.add_argument("--guidance", type=t.real(1.0), default=1.0, metavar="W",
                   help="flow:RUN: classifier-free guidance on the image, v = v_grey + W (v - v_grey) with v_grey "
                        "the velocity given a grey image (for a model trained with --image-dropout); default: 1, "
                        "none")
    p.add_argument("--guide", metavar="GROUPS",
                   help="with --guidance: guide only these action groups (move, head, waist, manip; joined by +, "
                        "e.g. move: the base motion and squat); default: all")
    p.add_argument("--min-walk-speed", type=t.real(0.0), default=0.0, metavar="M_PER_S",
                   help="VLA policies: with the walk flag on, a move command whose largest of |vx|, |vy|, "
                        "|yaw_rate| is under this is scaled up to it (the gait stands below 0.02; the expert "
                        "never walks below 0.029; e.g. 0.04); default: 0, off")
    p.add_argument("--steer", metavar="STEER_RUN",
                   help="haf:RUN / flow:RUN: steer the VLA with this `haf-drake steer` run")
    p.add_argument("--latency", default="none", type=t.latency,
                   help="VLA policies: a new chunk takes effect after none | measured (its inference time) | "
                        "SECONDS; default: none")


def cmd_export(args) -> int:
    """A run's best (or latest) checkpoint as a self-contained fp16 checkpoint."""
    from policies import checkpoint as ckpt

    target = Path(args.out)
    if target.is_dir() and any(target.iterdir()) and t.folder_kind(target) != "checkpoint":
        raise ValueError(f"{target} is a folder that is not a checkpoint: export replaces its target whole, "
                         "so it writes only to a new folder or over a checkpoint")
    out = ckpt.export_half(args.run, args.out, average=args.average)
    meta = ckpt.read_meta(out)
    sizes = {f.name: f.stat().st_size for f in sorted(out.iterdir())}
    summary = {"run": args.run, "exported_from": meta["extra"]["exported_from"],
               "averaged_with": meta["extra"].get("averaged_with", []), "out": str(out),
               "step": meta["step"], "model_kind": meta["model_kind"], "state_features": meta["state_features"],
               "bytes": sizes}
    print_table({k: v for k, v in summary.items() if k != "bytes"} | {"weights_mb": sizes[ckpt.WEIGHTS] / 1e6},
                title=f"export {args.run} -> {out} (fp16)")
    write_json(args.json, summary, kind=args.command)
    return 0


def cmd_dataset(args) -> int:
    """Validate datasets and load them back through the torch reader."""
    import numpy as np

    from policies.demo_dataset import DemoDataset
    from policies.lerobot import validate_dataset

    rows = []
    for root in args.roots:
        summary = validate_dataset(root)
        ds = DemoDataset(root, horizon=args.horizon)
        if len(ds) == 0:
            raise ValueError(f"{root}: a dataset without frames")
        item = ds[len(ds) // 2]
        stats = ds.stats
        rows.append({**summary, "root": root, "samples": len(ds),
                     "image": tuple(item["image"].shape), "state": tuple(item["state"].shape),
                     "actions": tuple(item["actions"].shape),
                     "mean_episode_s": round(summary["frames"] / max(summary["episodes"], 1) / ds.fps, 1),
                     "state_mean_abs": float(np.abs(np.asarray(stats["observation.state"]["mean"])).mean()),
                     "action_std_mean": float(np.asarray(stats["action"]["std"]).mean()),
                     "success": int(sum(bool(e.get("success")) for e in ds.episodes))})
    columns = ["root", "haf_task", "episodes", "frames", "fps", "mean_episode_s", "image", "state", "actions",
               "codec", "success"]
    if args.grasps:
        from .experiments.open_loop import grasp_spread
        from .sim.robots import controller_model, load_robot_spec

        for row in rows:
            spec = load_robot_spec(row["robot"])
            if row["action_dim"] != len(spec.channels):
                raise ValueError(f"{row['root']}: {row['action_dim']}-dimensional actions, robot {spec.name!r} "
                                 f"has {len(spec.channels)} command channels")
            row.update(grasp_spread(DemoDataset(row["root"], horizon=args.horizon), spec, controller_model(spec)))
        columns += ["grasps", "grasp_spread_m"]
    print_rows(rows, columns, title="datasets (validated, read back)")
    _write(args, {"datasets": rows})
    return 0


TRAIN_KINDS = ("flow", "haf", "haf-alljoint", "haf-armfirst", "act")


def _added_state_features(base: dict[str, int], given: dict[str, int]) -> dict[str, int] | None:
    """The state features `given` appends to a base model's (empty when equal), or None when the
    base's are not its leading ones."""
    head = dict(list(given.items())[:len(base)])
    if head != base:
        return None
    return dict(list(given.items())[len(base):])


def _goal_space_map(root: str, spec, hands):
    """The action relabelling of a goal-space base (`controllers.base_goal`), then hand space if
    `hands`: the map, the channel names and the features it reads (named after the first root:
    every root's recorded poses start with the pelvis, `tasks.rollout.object_pose_names`)."""
    import json

    from controllers.base_goal import POSES_KEY, GoalSpace, goal_names

    try:
        feats = json.loads((Path(root) / "meta" / "info.json").read_text())["features"]
        goal = GoalSpace(feats["action"]["names"], feats["observation.state"]["names"], feats[POSES_KEY]["names"])
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"--base-space goal: {root} lacks the recorded pelvis poses or names ({e!r}); "
                         "recollect it with this code's `haf-drake collect`") from None
    if hands is None:
        return goal.to_goal, goal.names, goal.features
    return (lambda a, f: hands.to_hand(goal.to_goal(a, f))), goal_names(hands.names), goal.features


def _training_data(data: list[str], spec, horizon: int, cache_gb: float | None, oracle: bool, arm_space: str,
                   aux_oracle: bool = False, base_space: str = "velocity"):
    """The demonstration datasets as a model of that kind reads them (with the oracle numbers
    as each item's training-only "aux" target if `aux_oracle`), and the HandSpace of a
    hand-space model (else None). The decoded-video cache holds the whole data unless
    `cache_gb` bounds it (below the data's size, random batches re-decode whole episodes)."""
    from policies.demo_dataset import DemoDataset

    from .sim.robots import controller_model
    from .tasks.oracle import ORACLE_KEY

    hands = None
    if arm_space == "hand":
        from controllers.hand_space import HandSpace

        hands = HandSpace(controller_model(spec))
    action_map, names, map_features = (hands.to_hand, hands.names, ()) if hands else (None, None, ())
    if base_space == "goal":
        action_map, names, map_features = _goal_space_map(data[0], spec, hands)
    ds = DemoDataset(data, horizon=horizon, cache_bytes=int((cache_gb or 0) * 2**30),
                     state_features=("observation.state", ORACLE_KEY) if oracle else ("observation.state",),
                     action_map=action_map, action_names=names, map_features=map_features,
                     aux_features=(ORACLE_KEY,) if aux_oracle else ())
    if len(ds.recorded_action_names) != len(spec.channels):
        raise ValueError(f"the datasets hold {len(ds.recorded_action_names)}-dimensional actions, robot "
                         f"{spec.name!r} has {len(spec.channels)} command channels")
    need = ds.decoded_bytes
    if cache_gb is None:
        ds.cache_bytes = need
    elif ds.cache_bytes < need:
        print(f"warning: --cache-gb {cache_gb:g} holds less than the decoded video ({need / 2**30:.1f} GiB): "
              "batches will decode episodes again and again (slow)", file=sys.stderr)
    return ds, hands


AUX_MIN_SPREAD = 0.02       # m: the least spread the perception head's oracle targets are standardized by
BASE_MOTION = ("vx", "vy", "yaw_rate", "walk")    # the move channels that decide where the robot stops


def _skip_noisy_stops(ds) -> list[int]:
    """Take the base motion of every episode collected with stance noise (and no restep, whose
    step on to the right stance is what it teaches) out of training; the episodes (indices into
    `ds.episodes`)."""
    noisy = [i for i, e in enumerate(ds.episodes) if e["info"].get("stance_noise") and not e["info"].get("restep")]
    if not noisy:
        raise ValueError("--skip-noisy-stops: none of these datasets' episodes was collected with --stance-noise")
    ds.skip_channels(noisy, [n for n in ds.action_names if n in BASE_MOTION + GOAL_NAMES])
    print(f"--skip-noisy-stops: no base motion trained in {len(noisy)} of {len(ds.episodes)} episodes", file=sys.stderr)
    return noisy


def _focus_weights(args, ds, spec, hands, noisy_stops):
    """The items' sampling weights of --grasp-focus and --stop-focus (the larger where both
    weight an item) times --source-weight's per folder, or None for uniform draws."""
    import numpy as np

    from .experiments.focus import grasp_focus_weights, source_weights, stop_focus_weights

    weights = []
    if args.grasp_focus != 1.0:
        weights.append(grasp_focus_weights(ds, spec, args.grasp_focus, hand_space=hands))
    if args.stop_focus != 1.0:
        weights.append(stop_focus_weights(ds, args.stop_focus, skip=noisy_stops))
        print(f"--stop-focus: {np.mean(weights[-1] != 1.0):.1%} of the items drawn {args.stop_focus:g} times as often",
              file=sys.stderr)
    focus = np.maximum.reduce(weights) if weights else None
    if args.source_weight:                       # a folder's weight multiplies its items' focus
        by_source = source_weights(ds, args.source_weight)
        focus = by_source if focus is None else focus * by_source
    return focus


def cmd_probe(args) -> int:
    """Open-loop metrics of a checkpoint on the episodes its training run held out."""
    from dataclasses import asdict

    from policies import checkpoint as ckpt
    from policies.lerobot import read_json
    from policies.train import TrainConfig, held_out_episodes, split_dataset

    from .experiments.open_loop import OpenLoopProbe
    from .sim.robots import controller_model, load_robot_spec
    from .tasks.oracle import ORACLE_KEY

    c = ckpt.load(args.checkpoint)
    recorded = c.meta.get("extra", {}).get("train_config", {})
    trained = {**asdict(TrainConfig()), "val_by_source": False, **recorded}   # runs before it: one draw
    seed = trained["seed"] if args.seed is None else args.seed
    val_episodes = trained["val_episodes"] if args.val_episodes is None else args.val_episodes
    spec = load_robot_spec(c.meta["robot"])
    features = ckpt.state_features(c.meta)
    if args.ablate == "oracle-swap" and ORACLE_KEY not in features:
        raise ValueError(f"--ablate oracle-swap: {args.checkpoint} is not an oracle-perception model")
    ds, hands = _training_data(args.data, spec, c.model.horizon, args.cache_gb, ORACLE_KEY in features,
                               ckpt.arm_space(c.meta), base_space=ckpt.base_space(c.meta))
    _, val = split_dataset(ds, trained["val_fraction"], seed, val_episodes, trained["val_by_source"])
    episodes = held_out_episodes(val)
    probe = OpenLoopProbe(ds, episodes, spec, controller_model(spec), execute=args.execute, seed=seed,
                          hand_space=hands, samples=args.samples, ablation=args.ablate)
    rows = ds.episodes
    summary = {"checkpoint": str(c.path), "step": c.meta.get("step"), "arm_space": ckpt.arm_space(c.meta),
               "samples": args.samples, "ablation": args.ablate,
               "oracle_perception": ORACLE_KEY in features,
               "held_out": [{"root": rows[e]["root"], "episode_index": rows[e]["episode_index"]} for e in episodes],
               **probe(c.model, c.normalizer)}
    print_table({k: v for k, v in summary.items() if k != "held_out"} | {"held_out": len(episodes)},
                title=f"open loop on held-out episodes: {args.checkpoint}")
    by_task: dict[str, list[int]] = {}
    for e in episodes:
        by_task.setdefault(read_json(Path(rows[e]["root"]) / "meta" / "info.json")["haf_task"], []).append(e)
    if len(by_task) > 1:                         # the tasks apart: one may hold what the mean hides
        summary["by_task"] = {task: OpenLoopProbe(ds, eps, spec, controller_model(spec), execute=args.execute,
                                                  seed=seed, hand_space=hands, samples=args.samples,
                                                  ablation=args.ablate)(c.model, c.normalizer)
                              for task, eps in sorted(by_task.items())}
        print_rows([{"task": task, **m} for task, m in summary["by_task"].items()],
                   ["task", "grasp_hand_error_m", "hand_position_error_m", "base_velocity_rms", "score_m"],
                   title="by task")
    _write(args, summary)
    return 0


def cmd_train(args) -> int:
    """Train a policy on demonstration datasets (checkpoints, resume, TensorBoard in --out)."""
    import torch

    from policies import checkpoint as ckpt
    from policies.factory import (
        build_policy,
        haf_from_flow,
        with_continuous_state,
        with_extra_state,
        with_image_keypoints,
        with_image_size,
    )
    from policies.layout import ActionLayout
    from policies.train import TrainConfig, group_channel_weights, held_out_episodes, split_dataset, train

    from .sim.robots import load_robot_spec

    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)            # a new model's initial weights follow --seed: a rerun trains the same
    spec = load_robot_spec(args.robot)
    from .sim.robots import controller_model

    if args.init:
        meta = ckpt.read_meta(args.init)     # a missing or corrupt --init: refused before the datasets load
        if ckpt.arm_space(meta) != args.arm_space:
            raise ValueError(f"--init {args.init} has arm space {ckpt.arm_space(meta)!r}, not --arm-space "
                             f"{args.arm_space}")
    folders = {Path(d).name for d in args.data}
    unknown = [name for name, _ in args.source_weight if name not in folders]
    if unknown:                               # refused before the datasets load
        raise ValueError(f"--source-weight: {unknown[0]!r} is not one of the --data folders "
                         f"({', '.join(sorted(folders))})")
    if (args.continuous_state or args.image_keypoints) and args.policy == "act":
        raise ValueError("--continuous-state and --image-keypoints are settings of the flow VLAs' tokens; ACT has none")
    if args.time_distribution and args.policy == "act":
        raise ValueError("--time-distribution is the flow VLAs' draw of flow times; ACT has none")
    if args.aux_oracle and (args.oracle or args.policy != "flow"):
        raise ValueError("--aux-oracle trains a single-stage vision model (--policy flow, without --oracle) "
                         "to see what the oracle numbers say")
    ds, hands = _training_data(args.data, spec, args.horizon, args.cache_gb, args.oracle, args.arm_space,
                               aux_oracle=bool(args.aux_oracle), base_space=args.base_space)
    noisy_stops = _skip_noisy_stops(ds) if args.skip_noisy_stops else []
    layout = ActionLayout(hands.group_slices() if hands else spec.group_slices())
    cfg = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, robot=spec.name, seed=args.seed,
                      warmup_steps=min(100, max(1, args.steps // 10)), val_episodes=args.val_episodes,
                      augment=not args.no_augment, grasp_focus=args.grasp_focus, stop_focus=args.stop_focus,
                      source_weights=args.source_weight,
                      image_dropout=args.image_dropout, group_weights=args.loss_weight,
                      val_every=max(1, min(200, args.steps // 5)), checkpoint_every=max(1, min(500, args.steps // 2)))
    group_channel_weights(layout, cfg.group_weights)        # refuses an unknown group before any loading
    # Validation holds out whole episodes; the statistics come from the training episodes only.
    train_ds, val_ds = split_dataset(ds, cfg.val_fraction, cfg.seed, cfg.val_episodes, cfg.val_by_source)
    normalizer = ds.compute_normalizer(train_ds.indices)
    if args.init:
        base_ckpt = ckpt.load(args.init, expect_layout=layout, expect_robot=spec.name,
                              expect_state_dim=ds.state_features["observation.state"])
        base_features = ckpt.state_features(base_ckpt.meta)
        added = _added_state_features(base_features, ds.state_features)
        if added is None:
            raise ValueError(f"--init {args.init} reads state {base_features}, these datasets give "
                             f"{ds.state_features} (a vision base takes --oracle; an oracle base needs it)")
        base = base_ckpt.model
        if added:                     # a vision base fine-tuned with --oracle: its oracle numbers become new tokens
            base = with_extra_state(base, sum(added.values()), seed=args.seed)
        if args.image_size is not None and args.image_size != base.config.image_size:
            base = with_image_size(base, args.image_size)   # fine-tuned at another resolution
        if args.continuous_state and not base.config.state_continuous:
            base = with_continuous_state(base)
        if args.image_keypoints and args.image_keypoints != base.config.image_keypoints:
            base = with_image_keypoints(base, args.image_keypoints, seed=args.seed)
        if args.time_distribution:    # a flow setting of training alone: the weights carry over
            base.config = base.config.replace(time_distribution=args.time_distribution)
        model = haf_from_flow(base, args.policy) if args.policy.startswith("haf") else base
        if not args.renormalize:      # fine-tuning keeps the units the base model was trained in
            kept = base_ckpt.normalizer.extended("state", normalizer) if added else base_ckpt.normalizer
            if ckpt.base_space(base_ckpt.meta) != args.base_space:   # ... but the move channels' new ones
                moved = GOAL_NAMES if args.base_space == "goal" else VELOCITY_NAMES
                kept = kept.with_channels("actions", normalizer, [ds.action_names.index(n) for n in moved])
            normalizer = kept
    else:
        sizes = {} if args.image_size is None else {"image_size": args.image_size}
        if args.continuous_state:
            sizes["state_continuous"] = True
        if args.image_keypoints:
            sizes["image_keypoints"] = args.image_keypoints
        if args.time_distribution:
            sizes["time_distribution"] = args.time_distribution
        model = build_policy(args.policy, layout, ds.state_dim, args.config, horizon=args.horizon,
                             language=args.language, **sizes)
    if args.ignore_state:
        unknown = [n for n in args.ignore_state if n not in ds.state_names]
        if unknown:
            raise ValueError(f"--ignore-state: unknown state entries {unknown}; the state has {ds.state_names}")
        normalizer = normalizer.without("state", [ds.state_names.index(n) for n in args.ignore_state])
    if args.aux_oracle:
        import numpy as np

        from policies.factory import with_aux_head

        aux = ds.aux_values(train_ds.indices)
        model = with_aux_head(model, aux.mean(0), np.maximum(aux.std(0), AUX_MIN_SPREAD), args.aux_oracle,
                              seed=args.seed)
    model.state_features = ds.state_features
    model.arm_space = args.arm_space
    model.base_space = args.base_space
    model.channel_names = {"state": ds.state_names, "actions": ds.action_names}
    probe = None
    if val_ds is not None:
        from .experiments.open_loop import OpenLoopProbe

        probe = OpenLoopProbe(ds, held_out_episodes(val_ds), spec, controller_model(spec), seed=args.seed,
                              hand_space=hands)
    if hasattr(model, "stage_loss"):
        model.stage_loss = args.haf_stage_loss
    weights = _focus_weights(args, ds, spec, hands, noisy_stops)
    summary = train(model, train_ds, cfg, args.out, resume=not args.restart, normalizer=normalizer,
                    val_dataset=val_ds, probe=probe, patience=args.patience, item_weights=weights)
    curve = summary.get("history", [])
    summary = {k: v for k, v in summary.items() if k not in ("history", "normalizer")}
    summary["checkpoint"] = str(summary.get("checkpoint"))
    held = held_out_episodes(val_ds)
    summary["val_episodes"] = [{"root": ds.episodes[e]["root"], "episode_index": int(ds.episodes[e]["episode_index"])}
                               for e in held]
    summary["state_features"] = ds.state_features
    summary["oracle_perception"] = bool(args.oracle)
    summary["aux_oracle_weight"] = args.aux_oracle
    summary["noisy_stop_episodes_without_base_motion"] = len(noisy_stops)
    summary["arm_space"] = args.arm_space
    summary["base_space"] = args.base_space
    summary["ignored_state"] = [ds.state_names[i] for i in normalizer.unseen("state")]
    summary["normalizer_from"] = args.init if args.init and not args.renormalize else "training episodes"
    summary["data"], summary["init"] = list(args.data), args.init       # what the run was trained from
    summary["image_size"] = model.config.image_size
    summary["continuous_state"] = bool(getattr(model.config, "state_continuous", False))
    summary["image_keypoints"] = int(getattr(model.config, "image_keypoints", 0))
    summary["loss_weights"] = dict(cfg.group_weights)
    summary["time_distribution"] = getattr(model.config, "time_distribution", None)
    print_table({"policy": args.policy, "episodes": len(ds.episodes), "held_out_episodes": len(held),
                 "samples": len(ds), **{k: v for k, v in summary.items() if k != "val_episodes"}},
                title=f"train {args.policy} -> {args.out}")
    _write(args, summary | {"curve": curve})          # every logged step: loss, validation, probe
    return 0


def _figure7_methods():
    from .experiments.figure7 import METHODS

    return METHODS


def _push_directions():
    from .experiments.pushes import DIRECTIONS

    return DIRECTIONS


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="haf-drake", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true",
                        help="log debug messages; show the traceback of an error")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("sim", help="simulate a scenario with the whole-body controller in the loop",
                       description="Simulate a scripted scenario (models/scenarios) in Drake with the "
                                   "Pinocchio whole-body QP (OSQP by default) in the loop.")
    _common(p, scenario=True)
    p.add_argument("--seeds", type=t.seed_list,
                   help="run several seeds (e.g. 0-9 or 0,3,5) and print one row per seed")
    p.add_argument("--task", type=t.task,
                   help="run a household task instead of a scenario (models/tasks/TASK.yaml)")
    p.add_argument("--policy", default="scripted", help="--task: who drives the robot; default: scripted (the expert)")
    p.add_argument("--ood", action="store_true", help="--task: the out-of-distribution variant")
    p.add_argument("--noise", type=t.non_negative, default=0.0,
                   help="--task: DART noise of the scripted expert; default: 0")
    _qp_solver_arg(p, None)
    _vla_args(p)
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("collect", help="collect scripted demonstrations into a LeRobot v3 dataset",
                       description="Roll out the scripted expert on seeds 0, 1, ... and write the successful "
                                   "episodes (head video, observation.state, action, instruction, score, "
                                   "milestones, privileged object poses) as a LeRobot v3 dataset. Resumable: "
                                   "rerun the same command to finish an interrupted collection.")
    p.add_argument("--task", type=t.task, required=True, help="task name (models/tasks)")
    p.add_argument("--episodes", type=t.count, required=True, help="number of episodes to keep")
    p.add_argument("--out", type=t.output_folder, required=True,
                   help="dataset folder (created, or resumed if it holds this task)")
    p.add_argument("--noise", type=t.non_negative, default=0.0,
                   help="DART noise scale (rad, m/s) on the executed command")
    p.add_argument("--stance-noise", type=t.non_negative, default=0.0, metavar="M",
                   help="the expert stops up to M metres off each stance (along and across its heading) and "
                        "reaches from there, so the grasp varies with where the item is seen; default: 0")
    p.add_argument("--restep", action="store_true",
                   help="with --stance-noise: the expert stops at the offset stance, then steps on to the right "
                        "one and reaches from there (demonstrations of correcting a stop that is off)")
    p.add_argument("--gaze-noise", type=t.non_negative, default=0.0, metavar="RAD",
                   help="the executed head pan wanders RAD (RMS; tilt 2/3 of it) off where the expert looks while "
                        "the dataset keeps its clean head command: the item is seen off the image centre and the "
                        "head pan no longer says where it is; default: 0")
    p.add_argument("--keep-failed", action="store_true", help="also keep episodes that did not reach all milestones")
    p.add_argument("--first-seed", type=t.seed, default=0,
                   help="first seed to try (the evaluation seeds 100-199 are skipped); default: 0")
    p.add_argument("--allow-eval-seeds", action="store_true",
                   help="also collect on the evaluation seeds 100-199 (never for data a policy is evaluated against)")
    p.add_argument("--duration", type=t.positive,
                   help="cut episodes at this many simulated seconds (default: the task's; with --takeover, at "
                        "least 50 s after the switch, time for the expert's whole script)")
    p.add_argument("--takeover", metavar="POLICY",
                   help="expert takeover (DAgger): POLICY (e.g. flow:RUN) drives until a seeded switch time in "
                        "--switch-window, then the expert takes over from the milestones reached; only the "
                        "expert's segment of successful episodes is kept")
    p.add_argument("--switch-window", type=t.window, metavar="A-B",
                   help="--takeover: switch times drawn uniformly in A-B simulated seconds; default: 4-16")
    _samples_arg(p)
    _robot(p)
    _outputs(p, "write the collection summary to PATH")
    _qp_solver_arg(p, "osqp")
    add_executor_args(p)
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser("regenerate", help="roll a collected dataset's episodes out again into a new folder",
                       description="Rebuild a dataset from its meta folder alone: each kept episode is rolled out "
                                   "again with its recorded seed, DART noise, takeover policy and switch time, in "
                                   "the same order, and compared with its recorded length and per-episode "
                                   "action and state means (meta/haf_regenerated.jsonl). Resumable.")
    p.add_argument("src", type=t.dataset_meta, help="collected dataset folder (its meta/ is enough)")
    p.add_argument("--out", type=t.output_folder, required=True, help="new dataset folder")
    _outputs(p, "write the summary to PATH")
    _qp_solver_arg(p, "osqp")
    add_executor_args(p)
    p.set_defaults(func=cmd_regenerate)

    p = sub.add_parser("train", help="train a VLA (flow, HAF variants) or ACT on demonstration datasets",
                       description="AdamW with warmup + cosine, gradient clipping, EMA, held-out validation, "
                                   "normalization statistics saved in the checkpoint, resume, TensorBoard "
                                   "logs under --out. HAF variants can start from a trained flow checkpoint "
                                   "(--init), with their new parameters set to reproduce it.")
    p.add_argument("--policy", required=True, choices=TRAIN_KINDS, help="model kind")
    p.add_argument("--data", nargs="+", required=True, help="LeRobot v3 dataset folders (from `collect`)")
    p.add_argument("--out", type=t.output_folder, required=True, help="run folder (resumed if it holds checkpoints)")
    p.add_argument("--init", help="a flow run or checkpoint to start from (HAF variants: their new parameters "
                                   "reproduce it); its normalization statistics are kept unless --renormalize")
    p.add_argument("--renormalize", action="store_true",
                   help="--init: recompute normalization statistics on the new training episodes")
    p.add_argument("--val-episodes", type=t.natural,
                   help="whole episodes held out for validation; default: 10%% of the episodes (at least 1)")
    p.add_argument("--patience", type=t.count,
                   help="stop after this many validations without a better open-loop score on the held-out "
                        "episodes (hand error + 1 s of base velocity error, m); default: run all --steps")
    p.add_argument("--haf-stage-loss", choices=["all", "sampled"], default="sampled",
                   help="HAF variants: train all three stages on every sample (eq. 4) or one stage drawn per "
                        "sample, counted three times (eq. 4 in expectation, 2 instead of 5 expert passes); "
                        "default: sampled")
    p.add_argument("--oracle", action="store_true",
                   help="oracle-perception variant: the target item's grasp point and its goal, in the pelvis "
                        "heading frame (privileged simulator poses), appended to the state; with a vision --init, "
                        "they become new state tokens beside its trained ones")
    p.add_argument("--arm-space", choices=("joint", "hand"), default="joint",
                   help="hand: each arm's joint targets are learned with its gripper pose relative to the "
                        "pelvis (relabelled by forward kinematics), which the closed loop reaches by inverse "
                        "kinematics from the predicted joints; default: joint")
    p.add_argument("--base-space", choices=("velocity", "goal"), default="velocity",
                   help="goal: the move group's vx, vy, yaw_rate are learned as the offset of the stance the "
                        "walk ends at (forward, left, yaw; relabelled from the recorded pelvis), which the closed "
                        "loop walks to; an --init of the other space keeps its weights, with new statistics for "
                        "those channels; default: velocity")
    p.add_argument("--ignore-state", type=lambda v: [n for n in v.split(",") if n], default=[], metavar="NAMES",
                   help="state entries the model never sees (normalized to zero in training and in the closed loop, "
                        "through the checkpoint's statistics), comma separated, e.g. base_vx,base_vy,base_yaw_rate: "
                        "the measured velocity a goal-space model would read the distance left from; default: none")
    p.add_argument("--continuous-state", action="store_true",
                   help="state tokens also carry their values continuously (a learned direction per entry times "
                        "the value, beside the 256-bin lookup, which reads nearby values as unrelated); with --init "
                        "the directions start at zero (single-stage flow); default: off")
    p.add_argument("--image-keypoints", type=t.integer(0), default=0, metavar="K",
                   help="K soft-argmax keypoint tokens among the image tokens (expected image coordinates of K "
                        "learned feature maps, finer than the token grid: Diffusion Policy's pooling); with --init "
                        "they are added to the base model (single-stage flow); default: 0, none")
    p.add_argument("--grasp-focus", type=t.positive, default=1.0, metavar="W",
                   help="draw the decisions of the 3 s before and 0.25 s after each gripper switch (the "
                        "reach, close and release, about 1/6 of the frames) W times as often; default: 1")
    p.add_argument("--stop-focus", type=t.positive, default=1.0, metavar="W",
                   help="draw the decisions of the 3 s before and 0.25 s after each stop of the walk (the end of "
                        "the approach) W times as often, in the episodes whose base motion is trained; with "
                        "--grasp-focus, an item both weight gets the larger weight; default: 1")
    p.add_argument("--source-weight", type=t.weights, default=(), metavar="FOLDER=W",
                   help="draw the items of the named dataset folders (the folder's name, e.g. "
                        "toy_storage_gaze_stance12=3) W times as often, times their --grasp-focus / --stop-focus "
                        "weight; comma separated; default: all 1")
    p.add_argument("--time-distribution", choices=["uniform", "beta"],
                   help="flow VLAs: the flow times trained on, uniform (the paper's eq. 3) or beta (pi0's "
                        "Beta(1.5, 1) toward the noise end, where the chunk rests on the observation alone); "
                        "with --init it replaces the base model's; default: the model's (uniform)")
    p.add_argument("--loss-weight", type=t.weights, default=(), metavar="GROUP=W",
                   help="weight the flow (or ACT) loss of an action group's channels W times the others', e.g. "
                        "move=4 (the base: velocities, walk flag, pelvis height), comma separated; every model "
                        "kind; validation loss stays unweighted; default: all 1")
    p.add_argument("--skip-noisy-stops", action="store_true",
                   help="in episodes collected with --stance-noise (without --restep), train no base motion ("
                        + ", ".join(BASE_MOTION) + "): their stops are off by design, the reach from there is "
                        "what they teach")
    p.add_argument("--no-augment", action="store_true",
                   help="train without image augmentation (random shift, brightness, contrast)")
    p.add_argument("--aux-oracle", type=t.positive, metavar="W",
                   help="vision models: a training-only perception head predicts the oracle numbers (the target "
                        "item's grasp point and its goal, in the pelvis heading frame) from the pooled prefix, its "
                        "standardized squared error added to the loss times W; the policy never reads them")
    p.add_argument("--image-dropout", type=t.probability, default=0.0, metavar="P",
                   help="replace each training image by a grey one with probability P, so that an --oracle "
                        "model must read its oracle numbers (one trained from a vision base ignores them); "
                        "default: 0")
    p.add_argument("--config", default="tiny", choices=["tiny", "small", "base", "default"],
                   help="model preset (base: flow and HAF only); default: tiny")
    p.add_argument("--image-size", type=t.count, metavar="PX",
                   help="square model input the head image is resized to (a multiple of 2**downsamples); "
                        "with a single-stage --init, the base is fine-tuned at this size (its image position "
                        "embeddings resampled); default: the preset's, or the base's")
    p.add_argument("--steps", type=t.count, default=1000, help="optimizer steps; default: 1000")
    p.add_argument("--batch-size", type=t.count, default=32, help="default: 32")
    p.add_argument("--lr", type=t.positive, default=3e-4, help="peak learning rate; default: 3e-4")
    p.add_argument("--horizon", type=t.count, default=100, help="action chunk H; default: 100 (the paper)")
    p.add_argument("--seed", type=t.seed, default=0, help="default: 0")
    p.add_argument("--restart", action="store_true", help="ignore checkpoints already in --out")
    p.add_argument("--language", default="auto", choices=["auto", "minilm", "learned"],
                   help="instruction encoder: the frozen all-MiniLM-L6-v2 (minilm), learned embeddings, or "
                        "minilm when installed (auto); default: auto")
    p.add_argument("--threads", type=t.count,
                   help="torch CPU threads (1 leaves a core to a simulation); default: torch's")
    p.add_argument("--cache-gb", type=t.non_negative,
                   help="bound of the decoded-video cache (about 1.3 GiB per 50 episodes at 128 x 96); "
                        "default: the whole data")
    _robot(p)
    _outputs(p, "write the training summary to PATH")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("probe", help="open-loop metrics of a checkpoint on its run's held-out episodes",
                       description="The probe training runs at every validation (base velocity, yaw rate, arm "
                                   "joints, hand position through forward kinematics, and the closing hand at "
                                   "each episode's first grasp), for any checkpoint, on the whole episodes its "
                                   "run held out (the same split from the same datasets, seed and count).")
    p.add_argument("checkpoint", type=t.existing_folder, help="a training run or checkpoint folder")
    p.add_argument("--data", nargs="+", required=True, help="the datasets the run was trained on, in the same order")
    p.add_argument("--val-episodes", type=t.natural, help="default: the run's")
    p.add_argument("--seed", type=t.seed, help="the split's seed; default: the run's")
    p.add_argument("--execute", type=t.count, default=40, help="commands executed per chunk; default: 40")
    _samples_arg(p)
    p.add_argument("--ablate", choices=ABLATIONS, default="none",
                   help="what the model reads: give each decision point another point's head image "
                        "(image-swap), a grey image (image-grey) or another point's oracle numbers "
                        "(oracle-swap, oracle models); default: none")
    p.add_argument("--cache-gb", type=t.non_negative, help="bound of the decoded-video cache; default: the whole data")
    _outputs(p, "write the metrics to PATH")
    p.set_defaults(func=cmd_probe)

    p = sub.add_parser("export", help="a training run's checkpoint as a self-contained fp16 checkpoint",
                       description="Write the run's best checkpoint (or its latest, or the checkpoint folder given) "
                                   "with float16 weights, its config and normalizer and no optimizer state: what "
                                   "is committed. It loads like any checkpoint (into float32 parameters).")
    p.add_argument("run", type=t.existing_folder, help="training run folder or checkpoint folder")
    p.add_argument("out", type=t.output_folder, help="checkpoint folder to write (replaced if it is one)")
    p.add_argument("--average", nargs="+", default=[], type=t.existing_folder, metavar="CHECKPOINT",
                   help="export the uniform mean of the run's weights and these checkpoints' (fine-tunes of "
                        "one model: same config and normalizer, else refused); default: none")
    _outputs(p, "write the export summary to PATH")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("dataset", help="validate LeRobot v3 datasets and read them back",
                       description="Check every referenced file and count, decode through the torch reader, "
                                   "print shapes, fps and statistics.")
    p.add_argument("roots", nargs="+", help="dataset folders")
    p.add_argument("--horizon", type=t.count, default=100, help="action chunk length H; default: 100")
    p.add_argument("--grasps", action="store_true",
                   help="also how alike the grasps are: the closing hand's commanded position relative to the "
                        "pelvis at each episode's first grasp, its mean and mean distance from it")
    _outputs(p, "write the summaries to PATH")
    p.set_defaults(func=cmd_dataset)

    p = sub.add_parser("eval", help="normalized milestone scores of a policy over tasks and seeds",
                       description="Roll out a policy on each task and seed and print the per-task normalized "
                                   "milestone score (achieved / 3 x 100), as the paper's Table 1.")
    p.add_argument("--policy", default="scripted", help="policy; default: scripted")
    p.add_argument("--tasks", type=t.tasks, default="all", help="comma separated task names, or all; default: all")
    p.add_argument("--seeds", type=t.seed_count_or_list, default="10",
                   help="a count N (seeds 0..N-1) or a list/range (0-19, 3,5); default: 10")
    p.add_argument("--ood", action="store_true", help="the out-of-distribution variants")
    p.add_argument("--duration", type=t.positive, help="episode time limit (s); default: each task's")
    _robot(p)
    _outputs(p, "write per-rollout and per-task results to PATH")
    _qp_solver_arg(p, "osqp")
    p.add_argument("--execute", type=t.count, default=40,
                   help="VLA policies: commands executed per chunk of H before replanning; default: 40 (the paper)")
    _vla_args(p)
    p.add_argument("--blind", action="store_true",
                   help="oracle-perception VLAs: a grey image in place of the head camera's, so the policy acts on "
                        "its oracle numbers and proprioception alone (is perception or control the limit?)")
    add_executor_args(p)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("steer",
                       help="HAF-Steer / DSRL / Noise BC: steer a frozen VLA's noise with SAC in the simulator",
                       description="Build the offline buffer from the task's demonstrations (flow inversion, DCT), "
                                   "behaviour-clone the steering actor, then (haf-steer, dsrl) run online episodes "
                                   "with the whole-body controller in the loop, one RL step per executed chunk, "
                                   "mixed offline-online SAC after each. Checkpoints after every episode; rerun the "
                                   "same command to resume. The VLA stays frozen.")
    p.add_argument("--vla", required=True, help="the frozen VLA: a `haf-drake train` run or checkpoint (flow or haf)")
    p.add_argument("--method", required=True, choices=["haf-steer", "dsrl", "noise-bc"], help="steering method")
    p.add_argument("--task", type=t.task, required=True, help="task name (models/tasks)")
    p.add_argument("--ood", action="store_true", help="steer on the out-of-distribution variant")
    p.add_argument("--episodes", type=t.natural, default=20, help="online episodes (noise-bc: none); default: 20")
    p.add_argument("--out", type=t.output_folder, required=True, help="steer run folder (resumed if it holds a run)")
    p.add_argument("--data", nargs="+", metavar="DIR", help="demonstrations of the task (one or more datasets); "
                                                           "default: data/TASK")
    _sac_args(p)
    p.add_argument("--k", type=t.count, default=8,
                   help="kept DCT coefficients, 1 <= K <= the VLA's horizon H; default: 8 (the paper)")
    p.add_argument("--fill", default="zero", choices=["zero", "noise"],
                   help="dropped DCT coefficients on decoding: zeros (the paper) or fresh noise; default: zero")
    p.add_argument("--refine-iters", type=t.natural, default=0,
                   help="fixed-point iterations per backward Euler step of the flow reversal (0: the paper's "
                        "plain backward integration); default: 0")
    p.add_argument("--seed", type=t.seed, default=0, help="default: 0")
    p.add_argument("--duration", type=t.positive, help="episode time limit (s); default: the task's")
    p.add_argument("--restart", action="store_true", help="start over, ignoring a run already in --out")
    _robot(p)
    _outputs(p, "write the run summary to PATH")
    p.set_defaults(func=cmd_steer)

    p = sub.add_parser("figure7", help="the paper's Figure 7: base / DSRL / Noise BC / HAF-Steer, ID and OOD",
                       description="For each frozen VLA, task, setting (in distribution and the shifted "
                                   "destination) and method: a `steer` run (none for the base model), then an "
                                   "evaluation on held-out seeds. Resumable: rerun the same command. Writes "
                                   "OUT/figure7.json, OUT/figure7.md and OUT/figure7.png.")
    p.add_argument("--vla", nargs="+", required=True, help="frozen VLAs as flow:RUN and/or haf:RUN")
    p.add_argument("--tasks", type=t.tasks,
                   help="comma separated task names; default: the paper's two, Toy Storage then Basket Transfer")
    p.add_argument("--methods", type=t.names(_figure7_methods, "method"), default="base,dsrl,noise-bc,haf-steer",
                   help="comma separated, of base, dsrl, noise-bc, haf-steer; default: all four")
    p.add_argument("--seeds", type=t.seed_list, default="100-109",
                   help="evaluation seeds; default: 100-109 (10 held-out rollouts)")
    p.add_argument("--episodes", type=t.natural, default=20,
                   help="online episodes per DSRL / HAF-Steer cell; default: 20")
    _sac_args(p)
    p.add_argument("--duration", type=t.positive,
                   help="time limit (s) of online episodes and evaluation rollouts; default: the task's")
    p.add_argument("--data-root", default="data", help="demonstrations of task T are in DATA_ROOT/T; default: data")
    p.add_argument("--dart", action="store_true",
                   help="the offline buffers also hold DATA_ROOT/T_dart (the DART demonstrations); use another --out")
    p.add_argument("--out", type=t.output_folder, default="results/figure7",
                   help="grid folder; default: results/figure7")
    p.add_argument("--report", action="store_true",
                   help="run nothing: write the table, JSON and bars from the finished cells")
    _outputs(p, json_help=None)
    add_executor_args(p)
    p.set_defaults(func=cmd_figure7)

    p = sub.add_parser("demo", help="the learned policy on a household task (or the upper-body demo), "
                                    "recorded to a Meshcat replay",
                       description="learned (default): the committed vision VLA finishing Basket Transfer on a "
                                   "held-out seed, in the closed loop with the whole-body controller; "
                                   "upper_body: the upper_body scenario. Either is written as a standalone "
                                   "Meshcat replay.")
    p.add_argument("which", nargs="?", choices=("learned", "upper_body"), default="learned",
                   help="which demo; default: learned")
    _common(p)
    p.set_defaults(seed=None)
    next(a for a in p._actions if a.dest == "seed").help = (
        f"learned: the task seed (default {LEARNED_DEMO['seed']}, a held-out seed); upper_body: the start-posture "
        "jitter (default 0)")
    p.add_argument("--record", metavar="HTML", type=t.output_file, default=DEMO_RECORD,
                   help=f"replay path; default: {DEMO_RECORD}")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("pushes", help="largest pelvis push survived per direction (bisection)",
                       description="Bisect the magnitude of a pelvis push the standing robot survives.")
    _common(p)
    p.add_argument("--directions", type=t.names(_push_directions, "direction"), default="front,back,left,right",
                   help="comma separated; default: all four")
    p.add_argument("--push-duration", type=t.positive, default=0.2, help="seconds the push lasts; default: 0.2")
    p.add_argument("--max-force", type=t.positive, default=800.0, help="upper end of the search (N); default: 800")
    p.add_argument("--resolution", type=t.positive, default=10.0, help="bisection resolution (N); default: 10")
    p.set_defaults(func=cmd_pushes)

    p = sub.add_parser("bench", help="benchmarks of the hot paths, with same-run baselines",
                       description="wbc: QP tick per solver split into model update, assembly and solve, next to "
                                   "Pinocchio's computeAllTerms and (with --tsid-python) TSID's C++ tick measured "
                                   "right before and after. qp: solvers and OSQP settings on recorded closed-loop "
                                   "QPs (time, iterations, torque error against an exact solve). sim: closed-loop "
                                   "standing and walking real-time factors per solver next to the same plant held by "
                                   "Drake's implicit joint PD. mpc: LIPM MPC solve time while walking next to the QP "
                                   "tick of the same run. vla: latency per chunk of HAF-VLA (3 stages x 10 steps) vs "
                                   "single-stage 10 and 30 steps, same backbone, with and without the prefix cache. "
                                   "steer: SAC updates/s, flow inversion per chunk, actor time per decision, each next "
                                   "to a baseline.")
    p.add_argument("what", choices=["wbc", "qp", "sim", "mpc", "vla", "steer"], help="what to measure")
    _robot(p)
    p.add_argument("--ticks", type=t.count, default=2000, help="wbc: number of QP ticks; default: 2000")
    p.add_argument("--rounds", type=t.count, default=3, help="wbc: replays per solver, in turn; default: 3")
    p.add_argument("--qp-solver", nargs="+", choices=list(QP_SOLVERS), metavar="NAME",
                   help=f"wbc/sim: solvers to measure ({', '.join(QP_SOLVERS)}); default: every installed one")
    p.add_argument("--tsid-python", metavar="PATH", type=t.existing_file,
                   help="wbc: the Python of a virtual environment with TSID (see ../shared/anchors/README.md); "
                        "runs the TSID anchor before and after and prints the ratio")
    p.add_argument("--tsid-script", metavar="PATH", type=t.existing_file,
                   help="wbc: the TSID anchor script; default: ../shared/anchors/tsid_talos_tick.py")
    p.add_argument("--duration", type=t.positive,
                   help="sim/mpc/qp: simulated seconds; default: 5 (sim), 8 (mpc), 3 (qp)")
    p.add_argument("--config", default="base", choices=["tiny", "small", "base"],
                   help="vla/steer: model preset; default: base (pi0.5-like proportions)")
    p.add_argument("--repeats", type=t.count, default=10, help="vla/steer: timed repeats per variant; default: 10")
    p.add_argument("--seed", type=t.seed, default=0, help="vla/steer: seed; default: 0")
    _outputs(p, "write machine-readable results to PATH")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run a subcommand; a user error prints `haf-drake: error: ...` and returns 2 (with its
    traceback under -v), a bad option argparse's usage and message."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as stop:            # argparse printed the usage and the error (or the help)
        return stop.code if isinstance(stop.code, int) else 2
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        t.check_outputs(args)             # nothing runs before the outputs are known to be writable
        return args.func(args)
    except USER_ERRORS as err:
        if args.verbose:
            traceback.print_exc()
        print(f"haf-drake: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("haf-drake: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
