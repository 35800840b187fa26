"""`haf-drake`: simulate, study and benchmark the whole-body stack from the command line."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from .report import print_rows, print_table, write_json

DEMO_RECORD = "out/demo.html"


def _common(p: argparse.ArgumentParser, *, scenario: bool = False) -> None:
    p.add_argument("--robot", default="talos", help="robot spec name (models/<robot>.yaml); default: talos")
    p.add_argument("--seed", type=int, default=0, help="seed of the start-posture jitter and of random commands; default: 0")
    p.add_argument("--json", metavar="PATH", help="write machine-readable results to PATH")
    if scenario:
        p.add_argument("--scenario", default="stand",
                       help="scenario name (models/scenarios/NAME.yaml) or a YAML path; default: stand")
        p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
        p.add_argument("--meshcat", action="store_true", help="show the simulation live in Meshcat (localhost), in real time")
        p.add_argument("--record", metavar="HTML", help="save a standalone Meshcat replay to HTML")


def parse_seeds(text: str) -> list[int]:
    """'0-9' or '0,3,5' -> a list of seeds."""
    seeds = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-", 1)
            seeds += list(range(int(a), int(b) + 1))
        elif part.strip():
            seeds.append(int(part))
    if not seeds:
        raise ValueError(f"--seeds {text!r}: expected e.g. 0-9 or 0,3,5")
    return seeds


SEED_COLUMNS = ["seed", "fell", "fall_time_s", "distance_m", "steps", "velocity_tracking_rms", "yaw_tracking_rms",
                "foot_slip_max_m", "qp_failures", "mpc_failures", "rtf"]


def cmd_sim(args) -> int:
    from tqdm import tqdm

    from .sim import run_scenario

    if args.seeds:
        runs = []
        for seed in tqdm(parse_seeds(args.seeds), desc=f"{args.scenario} seeds"):
            r, _ = run_scenario(args.scenario, robot=args.robot, duration=args.duration, seed=seed)
            runs.append(r)
        rows = [{**{k: r.get(k) for k in SEED_COLUMNS}, "qp_failures": r["qp"]["failures"],
                 "mpc_failures": r["mpc"]["failures"]} for r in runs]
        print_rows(rows, SEED_COLUMNS, title=f"sim {args.scenario}: {len(runs)} seeds")
        print(f"falls: {sum(r['fell'] for r in runs)} of {len(runs)}")
        write_json(args.json, {"scenario": args.scenario, "robot": args.robot, "falls": sum(r["fell"] for r in runs),
                               "runs": runs})
        return 0
    results, _ = run_scenario(args.scenario, robot=args.robot, duration=args.duration, seed=args.seed,
                              meshcat=args.meshcat, record=args.record, progress=True)
    print_table(results, title=f"sim {results['scenario']} ({results['robot']}, seed {args.seed})")
    write_json(args.json, results)
    if args.meshcat:
        input("Simulation done; Meshcat stays up until you press Enter. ")
    return 0


def cmd_demo(args) -> int:
    from .sim import run_scenario

    record = args.record or DEMO_RECORD
    print("demo: Talos balancing on the whole-body QP while head, waist, arms, grippers move and it squats")
    results, _ = run_scenario("upper_body", robot=args.robot, seed=args.seed, record=record, progress=True)
    print_table({k: results[k] for k in ("fell", "sim_time_s", "rtf", "qp", "tracking_rms", "foot_slip_max_m")},
                title="demo results")
    write_json(args.json, results)
    print(f"replay: open {Path(record).resolve()} in a browser")
    return 0


def cmd_pushes(args) -> int:
    from .pushes import DIRECTIONS, largest_push

    directions = args.directions.split(",")
    for d in directions:
        if d not in DIRECTIONS:
            raise ValueError(f"unknown direction {d!r}; valid: {', '.join(DIRECTIONS)}")
    from tqdm import tqdm

    rows = []
    for d in tqdm(directions, desc="push directions"):
        rows.append(largest_push(args.robot, d, duration=args.push_duration, high=args.max_force,
                                 resolution=args.resolution))
    print_rows(rows, ["direction", "duration_s", "largest_survived_N", "first_fall_N"],
               title=f"largest pelvis push survived ({args.robot}, {args.push_duration} s)")
    write_json(args.json, {"robot": args.robot, "results": rows})
    return 0


def cmd_bench(args) -> int:
    from . import bench

    if args.what == "wbc":
        results = bench.bench_wbc(args.robot, ticks=args.ticks)
        title = "whole-body QP tick"
    elif args.what == "sim":
        results = bench.bench_sim(args.robot, duration=args.duration or 5.0)
        title = "simulation real-time factor"
    elif args.what == "mpc":
        results = bench.bench_mpc(args.robot, duration=args.duration or 8.0)
        title = "locomotion MPC solve"
    elif args.what == "vla":
        from .policy_bench import bench_vla

        results = bench_vla(config=args.config, repeats=args.repeats, seed=args.seed)
        title = f"VLA latency per chunk ({args.config})"
    elif args.what == "steer":
        from .policy_bench import bench_steer

        results = bench_steer(config=args.config, repeats=args.repeats, seed=args.seed)
        title = f"HAF-Steer timings ({args.config})"
    else:  # argparse restricts choices; kept for clarity
        raise ValueError(f"unknown benchmark {args.what!r}")
    print_table(results, title=title)
    write_json(args.json, results)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="haf-drake", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("sim", help="simulate a scenario with the whole-body controller in the loop",
                       description="Simulate a scripted scenario (models/scenarios) in Drake with the "
                                   "Pinocchio + OSQP whole-body controller in the loop.")
    _common(p, scenario=True)
    p.add_argument("--seeds", help="run several seeds (e.g. 0-9 or 0,3,5) and print one row per seed")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("demo", help="the upper-body demo, recorded to a Meshcat replay",
                       description="Run the upper_body scenario and write a standalone Meshcat replay.")
    _common(p)
    p.add_argument("--record", metavar="HTML", help=f"replay path (default: {DEMO_RECORD})")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("pushes", help="largest pelvis push survived per direction (bisection)",
                       description="Bisect the magnitude of a pelvis push the standing robot survives.")
    _common(p)
    p.add_argument("--directions", default="front,back,left,right", help="comma separated; default: all four")
    p.add_argument("--push-duration", type=float, default=0.2, help="seconds the push lasts; default: 0.2")
    p.add_argument("--max-force", type=float, default=800.0, help="upper end of the search (N); default: 800")
    p.add_argument("--resolution", type=float, default=10.0, help="bisection resolution (N); default: 10")
    p.set_defaults(func=cmd_pushes)

    p = sub.add_parser("bench", help="benchmarks of the hot paths, with same-run baselines",
                       description="wbc: QP tick split into model update, assembly and OSQP solve, next to "
                                   "Pinocchio's computeAllTerms. sim: closed-loop standing and walking real-time "
                                   "factors next to the same plant held by Drake's implicit joint PD. mpc: LIPM "
                                   "MPC solve time while walking next to the QP tick of the same run. vla: "
                                   "latency per chunk of HAF-VLA (3 stages x 10 steps) vs single-stage 10 and 30 "
                                   "steps, same backbone, with and without the prefix cache. steer: SAC updates/s, "
                                   "flow inversion per chunk, actor time per decision, each next to a baseline.")
    p.add_argument("what", choices=["wbc", "sim", "mpc", "vla", "steer"], help="what to measure")
    p.add_argument("--robot", default="talos", help="robot spec name; default: talos")
    p.add_argument("--ticks", type=int, default=2000, help="wbc: number of QP ticks; default: 2000")
    p.add_argument("--duration", type=float, help="sim/mpc: simulated seconds; default: 5 (sim), 8 (mpc)")
    p.add_argument("--config", default="base", choices=["tiny", "small", "base"],
                   help="vla/steer: model preset; default: base (pi0.5-like proportions)")
    p.add_argument("--repeats", type=int, default=10, help="vla/steer: timed repeats per variant; default: 10")
    p.add_argument("--seed", type=int, default=0, help="vla/steer: seed; default: 0")
    p.add_argument("--json", metavar="PATH", help="write machine-readable results to PATH")
    p.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as err:
        print(f"haf-drake: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("haf-drake: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
