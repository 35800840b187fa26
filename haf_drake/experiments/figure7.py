"""The paper's Figure 7: base VLA, DSRL, Noise BC and HAF-Steer, in and out of distribution.

One cell per backbone x task x (ID, OOD) x method. A cell is a `haf-drake steer` run (none for
the base model) followed by an evaluation on held-out seeds. Steering and evaluation both
resume, so rerunning an interrupted grid only runs what is missing. Results go to
``OUT/figure7.json``, ``OUT/figure7.md`` (the table) and ``OUT/figure7.png`` (the bars).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from .recipe import Recipe
from .report import write_json
from .steer_loop import ONLINE_METHODS, check_recipe, demo_recipe, steer, steer_summary

METHODS = ("base", "dsrl", "noise-bc", "haf-steer")
METHOD_TITLES = {"base": "Base model", "dsrl": "DSRL", "noise-bc": "Noise BC", "haf-steer": "HAF-Steer"}
STEERABLE_KINDS = ("flow", "haf")     # the VLAs whose noise can be steered
DEFAULT_TASKS = ("toy_storage", "basket_transfer")   # the paper's, in its order
DEFAULT_SEEDS = tuple(range(100, 110))
# the recipe of grids written before it was recorded
LEGACY_RECIPE = {"bc_steps": 2000, "utd": 20, "duration": None, "dart": False, "bc_holdout": 0}


@dataclass(frozen=True)
class Cell:
    vla: str            # KIND:RUN, the frozen VLA
    task: str
    ood: bool
    method: str

    @property
    def kind(self) -> str:
        return self.vla.partition(":")[0]

    @property
    def run(self) -> str:
        return self.vla.partition(":")[2]

    @property
    def backbone(self) -> str:
        return f"{self.kind}-{Path(self.run).name}"

    @property
    def slug(self) -> str:
        return slug(self.backbone, self.task, self.ood, self.method)


def slug(backbone: str, task: str, ood: bool, method: str) -> str:
    """A cell's folder under OUT/eval and OUT/steer, and its name in `missing`."""
    return f"{backbone}/{task}{'-ood' if ood else ''}/{method}"


def grid(vlas: list[str], tasks: list[str], methods=METHODS, conditions=(False, True)) -> list[Cell]:
    from policies.checkpoint import read_meta

    for m in methods:
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; valid: {', '.join(METHODS)}")
    for v in vlas:
        kind, sep, run = v.partition(":")
        if not sep or kind not in STEERABLE_KINDS or not run:
            raise ValueError(f"--vla {v!r}: expected flow:RUN or haf:RUN")
        if not Path(run).exists():
            raise FileNotFoundError(f"--vla {v}: no run folder or checkpoint at {run}")
        read_meta(run)                     # a corrupt checkpoint: refused before any cell runs
    return [Cell(v, t, ood, m) for v in vlas for t in tasks for ood in conditions for m in methods]


def _evaluation(path: Path, seeds: list[int]) -> dict | None:
    """A finished evaluation of the same seeds at `path`, or None."""
    if not path.exists():
        return None
    result = json.loads(path.read_text())
    return result if result.get("seeds") == list(seeds) else None


def run_cell(cell: Cell, out: Path, *, seeds: list[int], episodes: int, bc_steps: int, utd: int,
             duration: float | None, data_root: Path, workers: int, backend: str, ray_address: str | None,
             progress: bool, report_only: bool = False, dart: bool = False, bc_holdout: int = 0) -> dict | None:
    """Steer (if the method does) and evaluate one cell; both resume. `report_only`: only a
    finished cell is read (None if it is not). The offline buffer holds ``data_root/TASK``, and
    with `dart` also ``data_root/TASK_dart``."""
    from .evaluate import evaluate_to

    eval_json = out / "eval" / f"{cell.slug}.json"
    steer_dir = None if cell.method == "base" else out / "steer" / cell.slug
    result = _evaluation(eval_json, seeds)
    if result is None and report_only:
        return None
    summary: dict = {}
    if steer_dir is not None:       # a finished cell is read back: its weights need not be here
        summary = steer_summary(steer_dir) if result is not None else steer(
            cell.run, cell.method, cell.task, steer_dir, data=_demonstrations(cell, data_root, dart), ood=cell.ood,
            episodes=episodes, bc_steps=bc_steps, bc_holdout=bc_holdout, utd=utd, duration=duration, progress=progress)
    if result is None:
        result = evaluate_to(eval_json, cell.vla, [cell.task], list(seeds), ood=cell.ood, workers=workers,
                             backend=backend, ray_address=ray_address, progress=progress, duration=duration,
                             steer=None if steer_dir is None else str(steer_dir))
    row = result["tasks"][cell.task]
    return {"backbone": cell.backbone, "kind": cell.kind, "task": cell.task, "ood": cell.ood,
            "method": cell.method, "success": row["success"], "rollouts": row["rollouts"],
            "score": row["score"], "falls": row["falls"], "jerk_rms": row["jerk_rms"],
            "milestones": [round(rate * row["rollouts"]) for rate in row["milestone_rates"]],
            "closest_grasp_m": row.get("closest_grasp_m"),
            "online_episodes": summary.get("online_episodes", 0),
            "online_successes": summary.get("online_successes", 0),
            "online_falls": summary.get("online_falls", 0),
            "online_jerk_rms": summary.get("jerk_rms_mean"), "eval": str(eval_json),
            "steer": None if steer_dir is None else str(steer_dir)}


def _demonstrations(cell: Cell, data_root: Path, dart: bool) -> list[Path]:
    return [data_root / cell.task, *([data_root / f"{cell.task}_dart"] if dart else [])]


def check_recipes(cells: list[Cell], out: Path, *, data_root: Path, dart: bool, bc_steps: int, bc_holdout: int) -> None:
    """Refuse, before anything runs or is written, a grid whose cells already hold steer runs
    made with other demonstrations or BC settings."""
    from policies.steer.steering import STEER_META

    for cell in cells:
        meta = out / "steer" / cell.slug / STEER_META
        if cell.method != "base" and meta.exists():
            check_recipe(json.loads(meta.read_text()),
                         demo_recipe(_demonstrations(cell, data_root, dart), bc_steps, bc_holdout), meta.parent)


def run_figure7(vlas: list[str], tasks: list[str], out: str | Path, *, methods=METHODS,
                seeds=DEFAULT_SEEDS, episodes: int = 20, bc_steps: int = 2000, utd: int = 20,
                duration: float | None = None, data_root: str | Path = "data", workers: int = 1,
                backend: str = "serial", ray_address: str | None = None, progress: bool = True,
                report_only: bool = False, dart: bool = False, bc_holdout: int = 0) -> dict:
    """Every cell of the grid (resuming finished work), then the JSON, table and plot.
    `duration` limits online episodes and evaluation rollouts alike; demonstrations of task T
    are read from ``data_root/T`` (and ``data_root/T_dart`` with `dart`); `bc_holdout` of them
    early-stop BC. `report_only`: run nothing, report the finished cells."""
    from tqdm import tqdm

    from ..tasks.specs import load_task

    for t in tasks:
        load_task(t)
    out = Path(out)
    cells = grid(vlas, tasks, methods)
    recipe = {"online_episodes": episodes, "bc_steps": bc_steps, "utd": utd, "duration": duration, "dart": dart,
              "bc_holdout": bc_holdout}
    check_recipes(cells, out, data_root=Path(data_root), dart=dart, bc_steps=bc_steps, bc_holdout=bc_holdout)
    rows, missing = [], []
    for cell in tqdm(cells, desc="figure 7", disable=not progress or report_only):
        row = run_cell(cell, out, seeds=list(seeds), episodes=episodes, bc_steps=bc_steps, utd=utd,
                       duration=duration, data_root=Path(data_root), workers=workers, backend=backend,
                       ray_address=ray_address, progress=progress, report_only=report_only, dart=dart,
                       bc_holdout=bc_holdout)
        if row is None:
            missing.append(cell.slug)
            continue
        rows.append(row)
        _write_merged(out, rows, missing, list(seeds), recipe)           # a partial grid is kept
    result = _write_merged(out, rows, missing, list(seeds), recipe)
    rows = result["cells"]
    if rows:                                 # with nothing finished, the JSON says what is missing
        (out / "figure7.md").write_text(markdown_table(rows))
        plot(rows, out / "figure7.png")
    return result


def _slug(row: dict) -> str:
    return slug(row["backbone"], row["task"], row["ood"], row["method"])


def _write_merged(out: Path, rows: list[dict], missing: list[str], seeds: list[int], recipe: dict) -> dict:
    """Write ``OUT/figure7.json``: this run's cells, plus the cells of other backbones, tasks or
    methods it already reports for the same seeds and recipe (with their evaluation still on
    disk), so that grids run one task or backbone at a time add up to one figure. The file is
    locked while it is read and rewritten, so processes sharing OUT keep each other's cells."""
    import fcntl

    path = out / "figure7.json"
    out.mkdir(parents=True, exist_ok=True)
    with open(out / ".figure7.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        old = json.loads(path.read_text()) if path.exists() else {}
        asked = Recipe(recipe, defaults=LEGACY_RECIPE)
        made = old.get("recipe", {"online_episodes": old.get("online_episodes_planned")})
        if old.get("seeds") != seeds or not asked.matches(made):
            old = {}
        mine = {_slug(r) for r in rows}
        kept = [r for r in old.get("cells", [])
                if _slug(r) not in mine and (out / "eval" / f"{_slug(r)}.json").exists()]
        cells = sorted(rows + kept, key=_cell_order)
        done = {_slug(r) for r in cells}
        result = {"seeds": seeds, "recipe": recipe, "online_episodes_planned": recipe["online_episodes"],
                  "cells": cells, "missing": [m for m in dict.fromkeys([*old.get("missing", []), *missing])
                                              if m not in done]}
        write_json(path, result)
    return result


def _cell_order(r: dict) -> tuple:
    """Backbone, then the paper's tasks in its order (others after, by name), ID before OOD, methods."""
    task = DEFAULT_TASKS.index(r["task"]) if r["task"] in DEFAULT_TASKS else len(DEFAULT_TASKS)
    return r["backbone"], task, r["task"], r["ood"], METHODS.index(r["method"])


def markdown_table(rows: list[dict]) -> str:
    """Successes out of the rollouts per (backbone, task, condition) x method, with the online
    episodes (and their falls) and jerk; then the milestones reached and the mean score."""
    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    online = [m for m in methods if m in ONLINE_METHODS]
    titles = [METHOD_TITLES[m] for m in methods]
    groups: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        groups.setdefault((r["backbone"], r["task"], r["ood"]), {})[r["method"]] = r

    def table(head: list[str], cell) -> list[str]:
        lines = ["| " + " | ".join(["backbone", "task", "setting", *head]) + " |", "|" + "---|" * (3 + len(head))]
        for (backbone, task, ood), by in groups.items():
            lines.append("| " + " | ".join([backbone, task, "OOD" if ood else "ID", *cell(by)]) + " |")
        return lines

    def same_order(by, fmt, ms=methods) -> str:
        return " / ".join(fmt(by[m]) if m in by else "-" for m in ms)

    online_titles = " / ".join(METHOD_TITLES[m] for m in online)
    online_head = [f"online episodes (falls; jerk RMS), {online_titles}"] if online else []
    successes = table(
        [*titles, *online_head, "jerk RMS (rad/s^3), same order as the methods"],
        lambda by: [*(f"{by[m]['success']}/{by[m]['rollouts']}" if m in by else "-" for m in methods),
                    *([same_order(by, _online, online)] if online else []),
                    same_order(by, lambda r: "-" if r["jerk_rms"] is None else f"{r['jerk_rms']:.0f}")])
    progress = table(
        [f"{t}: score; milestones 1/2/3; closest, m" for t in titles],
        lambda by: [_progress(by[m]) if m in by else "-" for m in methods])
    return "\n".join([*successes, "", "The mean score (0-100), the milestones reached (of the rollouts) and the mean "
                      "closest approach of a hand to the target item:", "", *progress]) + "\n"


def _progress(row: dict) -> str:
    closest = row.get("closest_grasp_m")
    return (f"{row['score']:.1f}; {'/'.join(str(n) for n in row.get('milestones', []))}; "
            f"{'-' if closest is None else f'{closest:.2f}'}")


def _online(row: dict) -> str:
    jerk = row.get("online_jerk_rms")
    return f"{row['online_episodes']} ({row['online_falls']}; {'-' if jerk is None else f'{jerk:.0f}'})"


def plot(rows: list[dict], path: Path) -> None:
    """Grouped bars, one group per backbone x task x setting: successes per method (top) and
    the mean milestone score (bottom, which shows progress where nothing succeeds)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    methods = [m for m in METHODS if any(r["method"] == m for r in rows)]
    groups = list(dict.fromkeys((r["backbone"], r["task"], r["ood"]) for r in rows))
    x = np.arange(len(groups))
    w = 0.8 / max(1, len(methods))
    top = max((r["rollouts"] for r in rows), default=10)
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(max(6.0, 1.6 * len(groups)), 5.6))
    for ax, key, label, ymax in ((axes[0], "success", f"successes / {top}", top),
                                 (axes[1], "score", "mean score (0-100)", 100)):
        for i, m in enumerate(methods):
            ys = [next((r[key] for r in rows if (r["backbone"], r["task"], r["ood"]) == g and r["method"] == m), 0)
                  for g in groups]
            ax.bar(x + (i - (len(methods) - 1) / 2) * w, ys, w, label=METHOD_TITLES[m])
        ax.set_ylim(0, 1.25 * ymax)          # headroom for the legend
        ax.set_ylabel(label)
    axes[0].legend(fontsize=7, ncol=len(methods), loc="upper center")
    axes[1].set_xticks(x, [f"{b}\n{t}\n{'OOD' if o else 'ID'}" for b, t, o in groups], fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
