"""Results as JSON files and as readable tables."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from policies.atomic import write_text_atomic


def _clean(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


WRITTEN_BY = "written_by"      # the subcommand a result came from: "haf-drake eval"


def write_text(path: str | Path, text: str) -> None:
    """Write `text` to `path` atomically (`policies.atomic`)."""
    write_text_atomic(path, text)


def write_json(path: str | Path | None, data: dict, kind: str | None = None) -> None:
    """Write `data` atomically; `kind` (a subcommand) is stamped first as ``written_by``."""
    if not path:
        return
    if kind is not None:
        data = {WRITTEN_BY: f"haf-drake {kind}", **data}
    write_text(path, json.dumps(_clean(data), indent=2) + "\n")


def write_jsonl(path: str | Path, rows) -> None:
    """Write `rows` atomically, one JSON object a line (the whole file each time)."""
    write_text(path, "".join(json.dumps(r, default=float) + "\n" for r in rows))


def check_json_target(path: str | Path, kind: str, option: str = "JSON") -> None:
    """Refuse to overwrite a file that is not a JSON object, or a result stamped by another
    subcommand than `kind` (results from before the stamp are taken as any kind)."""
    path = Path(path)
    if not path.exists():
        return
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError):
        data = None
    was = data.get(WRITTEN_BY, f"haf-drake {kind}") if isinstance(data, dict) else None
    if was != f"haf-drake {kind}":
        held = f"a result of `{was}`" if isinstance(was, str) else "no haf-drake result"
        raise ValueError(f"{option} {path} holds {held}, not one of `haf-drake {kind}`: use another path, "
                         "or --force")


def _fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value)
    if isinstance(value, float):
        if value == 0:
            return "0"
        return f"{value:.4g}" if abs(value) < 1e4 else f"{value:.0f}"
    return str(value)


def flat_table(data: dict, prefix: str = "") -> list[tuple[str, str]]:
    rows = []
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            rows += flat_table(value, name + ".")
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            rows.append((name, f"{len(value)} entries"))
        else:
            rows.append((name, _fmt(value)))
    return rows


def print_table(data: dict, title: str | None = None) -> None:
    rows = flat_table(data)
    width = max((len(k) for k, _ in rows), default=0)
    if title:
        print(title)
        print("-" * max(len(title), width + 12))
    for key, value in rows:
        print(f"{key:<{width}}  {value}")


def print_rows(rows: list[dict], columns: list[str], title: str | None = None) -> None:
    """A column table (one row per dict)."""
    cells = [[_fmt(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) if cells else len(c) for i, c in enumerate(columns)]
    if title:
        print(title)
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths)))
    print("  ".join("-" * w for w in widths))
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths)))


def plot_training_curves(runs: dict[str, str | Path], out: str | Path) -> Path:
    """Training loss, held-out loss and the open-loop probe (hand error, base velocity RMS) of
    `train --json` results, one line per run (label -> JSON path), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("loss", "training loss"), ("val_loss", "held-out loss (whole episodes)"),
              ("probe/hand_position_error_m", "held-out hand error, m"),
              ("probe/base_velocity_rms", "held-out base velocity RMS, m/s")]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.2))
    for label, path in runs.items():
        curve = json.loads(Path(path).read_text())["curve"]
        for ax, (key, _) in zip(axes, panels):
            pts = [(h["step"], h[key]) for h in curve if key in h]
            if pts:
                ax.plot(*zip(*pts), label=label, marker="." if key != "loss" else None)
    for ax, (key, title) in zip(axes, panels):
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def success_interval(successes: int, n: int) -> list[float] | None:
    """95% Wilson interval of a binomial success rate (scipy), or None without rollouts."""
    if n == 0:
        return None
    from scipy.stats import binomtest

    ci = binomtest(successes, n).proportion_ci(confidence_level=0.95, method="wilson")
    return [float(ci.low), float(ci.high)]


def mean_of(values) -> float | None:
    """The mean of the values that are not None, or None if there are none."""
    v = [float(x) for x in values if x is not None]
    return float(np.mean(v)) if v else None
