"""The training-curve figure reads `train --json` results."""

import json

from haf_drake.experiments.report import plot_training_curves


def test_curves_of_two_runs(tmp_path):
    for name, scale in (("a", 1.0), ("b", 0.5)):
        curve = [{"step": s, "loss": scale / s} for s in range(25, 425, 25)]
        curve += [{"step": s, "val_loss": scale / s, "probe/hand_position_error_m": 0.1 * scale,
                   "probe/base_velocity_rms": 0.05} for s in (200, 400)]
        (tmp_path / f"{name}.json").write_text(json.dumps({"curve": curve}))
    out = plot_training_curves({"a": tmp_path / "a.json", "b": tmp_path / "b.json"}, tmp_path / "fig" / "c.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
