"""Slow: the recorded replay opens in a real headless browser and draws the robot with WebGL."""

import shutil
import subprocess

import numpy as np
import pytest

from haf_drake.sim.closed_loop import run_scenario

pytestmark = pytest.mark.slow

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
                  "--use-angle=swiftshader", "--disable-quic", "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync", "--window-size=800,600",
                  "--virtual-time-budget=15000"]


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "stand.html"
    run_scenario("stand", duration=0.5, record=out)
    return out


def chromium(tmp_path, *args):
    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("Debian's chromium is required for this slow test (make test-slow installs it)")
    cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'profile'}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def test_replay_has_a_webgl_canvas(replay, tmp_path):
    dom = chromium(tmp_path, "--dump-dom", replay.as_uri()).stdout
    assert "<canvas" in dom


def test_replay_draws_the_robot(replay, tmp_path):
    from PIL import Image

    shot = tmp_path / "shot.png"
    chromium(tmp_path, f"--screenshot={shot}", replay.as_uri())
    image = np.asarray(Image.open(shot).convert("RGB")).astype(float)
    h, w, _ = image.shape
    centre = image[h // 8: h // 2, 3 * w // 8: 5 * w // 8]     # where the three-quarter view puts the torso
    sky = image[: h // 16, : w // 8]
    assert image.std() > 10.0                                   # a drawn scene, not a blank page
    # The robot's dark limbs and shells stand out from the uniform background behind them.
    assert np.abs(centre - sky.mean(axis=(0, 1))).sum(axis=-1).max() > 150
