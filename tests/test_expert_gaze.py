"""The expert keeps what it walks to in the head image, as a teleoperator's head does.

Every approach that ends at a pick or place stance is checked every 0.25 s over its last 2 s of
walking and the stop that follows, in the head camera's label image: the item to pick must cover
pixels; for a place, the destination fixture must cover pixels and the place point must lie
within the image's columns (the head turned to it). The place point itself may fall a little
below the image's lower edge when close: at reach distance and table height it lies further
down than the head's tilt and the expert's small lean while carrying reach. The images are
rendered after the run from the recorded states (the camera is built but never rendered while
driving). Over the same windows the head's commands move smoothly: no jump between two ticks.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import PerceptionProperties, RenderLabel, Role
from pydrake.systems.sensors import CameraInfo

from haf_drake.agents.experts import ScriptedExpert
from haf_drake.tasks.rollout import run_task_episode

SAMPLE_EVERY = 0.25          # s
WINDOW = 2.0                 # s of walking before the stop, then the stop itself
FIXTURE_LABEL = 30000        # a render label no plant body uses
MIN_ITEM_PIXELS = 3          # of 128 x 96; the toy seen from the stance covers about 35
MIN_FIXTURE_PIXELS = 50
MAX_HEAD_STEP = 0.1          # rad between two ticks (the old "look where you go" flipped by 1.0)
# Simulated seconds that cover the pick stance, and the place stance (observed + about 3-6 s).
RUN_FOR = {"pick": 10.0, "place": 40.0}


class RecordingExpert(ScriptedExpert):
    """The scripted expert, keeping each tick's state and clean command."""

    uses_camera = True      # build the head camera (rendered only afterwards)

    def reset(self, *args) -> None:
        super().reset(*args)
        self.ticks = []
        self.executed_minus_label = []

    def act(self, obs):
        cmd = super().act(obs)
        self.ticks.append((obs.t, obs.q.copy(), obs.v.copy(), {k: v[0] for k, v in obs.scene.objects.items()},
                           self.last_label.copy()))
        self.executed_minus_label.append(cmd - self.last_label)
        return cmd


def approach_targets(result) -> list[tuple[str, str, np.ndarray | None]]:
    """(kind, name, point) for the pick and place approaches, in the order the script walks them."""
    inst = result.instance
    target = inst.spec.target
    item = target["item"]
    if "onto" in target:                                        # basket transfer
        at = target.get("at", [0.0, 0.0])
        place = inst.surface_pose(target["onto"]) @ np.array([at[0], at[1], 0.0])
        fixture = target["onto"]
    else:                                                       # toy storage
        fixture = target["into"]
        place = inst.poses[fixture] @ np.array([0.0, 0.0, inst.models[fixture].inside["rim"] + 0.12])
    # walk_to order in both scripts: to the item, back off, to the place
    return [("pick", item, None), ("back", "", None), ("place", fixture, place)]


class HeadView:
    """Renders the head camera's label image for a recorded state of the run."""

    def __init__(self, result, fixture: str | None = None):
        b = result.station
        self.plant, self.sensor, self.instance, self.smap = b.handles.plant, b.camera, b.handles.instance, \
            b.handles.state_map
        self.context = result.diagram.CreateDefaultContext()
        self.pctx = self.plant.GetMyMutableContextFromRoot(self.context)
        self.sctx = self.sensor.GetMyContextFromRoot(self.context)
        # Welded furniture shares the world's label: give the fixture's visuals a label of their own.
        sg = b.handles.scene_graph
        sg_ctx = sg.GetMyMutableContextFromRoot(self.context)
        inspector = sg.model_inspector()
        source = self.plant.get_source_id()
        for gid in inspector.GetAllGeometryIds(Role.kPerception):
            if fixture and inspector.GetName(gid).split("::")[-1].startswith(f"{fixture}_"):
                props = PerceptionProperties(inspector.GetPerceptionProperties(gid))
                props.UpdateProperty("label", "id", RenderLabel(FIXTURE_LABEL))
                sg.RemoveRole(sg_ctx, source, gid, Role.kPerception)
                sg.AssignRole(sg_ctx, source, gid, props)
        cam = b.handles.robot.spec.camera
        self.K = CameraInfo(cam.width, cam.height, np.deg2rad(cam.fov_y_deg)).intrinsic_matrix()
        self.size = (cam.width, cam.height)
        self.cam_frame = self.plant.GetFrameByName(cam.frame, self.instance)

    def labels(self, q, v, objects) -> np.ndarray:
        self.plant.SetPositionsAndVelocities(self.pctx, self.instance, self.smap.pin_to_drake(q, v))
        for name, X in objects.items():
            body = self.plant.GetBodyByName(name, self.plant.GetModelInstanceByName(name))
            self.plant.SetFreeBodyPose(self.pctx, body, X)
        return np.array(self.sensor.label_image_output_port().Eval(self.sctx).data)[:, :, 0]

    def project(self, p_W) -> np.ndarray | None:
        """Pixel (u, v) of a world point, or None when it is behind the camera."""
        p_C = self.cam_frame.CalcPoseInWorld(self.pctx).inverse() @ np.asarray(p_W)
        if p_C[2] <= 0.05:
            return None
        uvw = self.K @ p_C
        return uvw[:2] / uvw[2]

    def item_label(self, name: str) -> int:
        return int(self.plant.GetBodyByName(name, self.plant.GetModelInstanceByName(name)).index())


def gaze_report(task: str, seed: int, upto: str = "place", gaze_noise: float = 0.0):
    """Run the expert (with `gaze_noise`) up to the `upto` ("pick" or "place") stance and measure
    what the head sees in each checked window. Returns rows (approach, t, visible, details), the
    summary, the expert."""
    expert = RecordingExpert(gaze_noise=gaze_noise)
    result = run_task_episode(task, seed, expert, duration=RUN_FOR[upto])
    times = np.array([t for t, *_ in expert.ticks])
    walk = np.array([cmd[result.station.layout.index("walk")] for *_, cmd in expert.ticks])
    starts = [t for t, what, _ in expert.events if what == "walk_to"]
    stances = [t for t, what, _ in expert.events if what == "stance"]
    targets = approach_targets(result)[:1 if upto == "pick" else None]
    assert len(stances) >= len(targets), f"run too short for {upto}: {expert.events}"
    head = np.array([cmd[[result.station.layout.index("pan"), result.station.layout.index("tilt")]]
                     for *_, cmd in expert.ticks])
    rows = []
    for (kind, name, point), t0, t_stance in zip(targets, starts, stances):
        if kind == "back":
            continue
        t_stop = float(times[(times > t0) & (walk < 0.5)][0])
        t_from = max(t0, t_stop - WINDOW)
        window = (times >= t_from) & (times <= t_stance)
        step = float(np.abs(np.diff(head[window], axis=0)).max())
        rows.append((f"{kind} head", round(t_stop, 2), step <= MAX_HEAD_STEP, {"max_step": round(step, 3)}))
        view = HeadView(result, name if kind == "place" else None)
        for t in np.arange(t_from, t_stance + 1e-6, SAMPLE_EVERY):
            k = int(np.argmin(abs(times - t)))
            _, q, v, objects, _ = expert.ticks[k]
            lab = view.labels(q, v, objects)
            if kind == "pick":
                px = int((lab == view.item_label(name)).sum())
                ok, details = px >= MIN_ITEM_PIXELS, {"item_px": px}
            else:
                uv = view.project(point)
                px = int((lab == FIXTURE_LABEL).sum())
                ok = uv is not None and 0 <= uv[0] < view.size[0] and px >= MIN_FIXTURE_PIXELS
                details = {"place_uv": None if uv is None else [round(float(c), 1) for c in uv], "fixture_px": px}
            rows.append((kind, round(float(times[k]), 2), bool(ok), details))
    return rows, result.summary, expert


def _check(task: str, seed: int, upto: str = "place") -> None:
    rows, summary, _ = gaze_report(task, seed, upto)
    assert not summary.fell, summary
    kinds = {"pick", "pick head"} | (set() if upto == "pick" else {"place", "place head"})
    assert {kind for kind, *_ in rows} == kinds, rows
    hidden = [r for r in rows if not r[2]]
    assert not hidden, f"{task} seed {seed}: target out of view or head jumping: {hidden}"


def test_toy_in_view_through_both_approaches():
    _check("toy_storage", 3)


def test_basket_in_view_through_pick_approach():
    _check("basket_transfer", 3, upto="pick")


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
@pytest.mark.parametrize("task", ["toy_storage", "basket_transfer"])
def test_target_in_view_through_approaches_more_seeds(task, seed):
    _check(task, seed)


def test_gaze_noise_turns_the_executed_head_off_the_item_which_stays_in_view():
    """`--gaze-noise`: the executed head pan wanders off the clean command the dataset keeps (RMS
    near the asked 0.12 rad, bounded), nothing else is perturbed, and the toy stays in the image
    over the approach; its pan no longer says where the item is."""
    rows, summary, expert = gaze_report("toy_storage", 3, "pick", gaze_noise=0.12)
    assert not summary.fell
    hidden = [r for r in rows if not r[2]]
    assert not hidden, f"toy out of view or head jumping under gaze noise: {hidden}"
    layout = expert.layout
    off = np.array(expert.executed_minus_label)
    head = [layout.index("pan"), layout.index("tilt")]
    others = [i for i in range(layout.dim) if i not in head]
    assert np.abs(off[:, others]).max() == 0.0
    pan_rms = float(np.sqrt(np.mean(off[:, head[0]] ** 2)))
    assert 0.03 < pan_rms < 0.2, pan_rms            # a few draws in 10 s (0.114 over a whole episode)
    assert np.abs(off[:, head[0]]).max() <= 2.5 * 0.12 + 1e-9
    assert np.abs(off[:, head[1]]).max() <= 2.5 * 0.08 + 1e-9
    assert np.abs(np.diff(off[:, head], axis=0)).max() <= MAX_HEAD_STEP      # a glance, not a jump


def test_gaze_noise_is_the_experts_and_must_be_an_rms():
    from haf_drake.agents.registry import make_policy

    with pytest.raises(ValueError, match="gaze noise"):
        make_policy("flow:checkpoints/flow_place", 0, gaze_noise=0.1)
    with pytest.raises(ValueError, match="gaze_noise"):
        ScriptedExpert(gaze_noise=-0.1)
