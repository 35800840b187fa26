"""Typed configuration (issue 18, item 3): every YAML file in models/ is loaded strictly, a
misspelled key anywhere is refused naming the key and the file, what a file says is what its
loader gives, and a scenario's `plant:` / `controller:` settings reach the built diagram."""

from __future__ import annotations

import pytest
import yaml

from controllers.robot_spec import (
    COMMAND_GROUPS,
    Camera,
    CommandChannel,
    Foot,
    Frame,
    Gripper,
    SpecError,
    load_spec_file,
)
from controllers.strict_yaml import check_fields
from haf_drake.sim.paths import MODELS_DIR, SCENARIOS_DIR
from haf_drake.sim.robots import ROBOTS, load_robot_spec
from haf_drake.sim.scenario import (
    Push,
    RandomCommands,
    Segment,
    available_scenarios,
    load_scenario,
    parse_scenario,
    scenarios_dir,
)
from haf_drake.tasks import scene
from haf_drake.tasks import specs as tasks


def _raw(path):
    return yaml.safe_load(path.read_text())


# ---------------------------------------------------------------- a misspelled key, by file kind

def test_robot_spec_refuses_a_misspelled_group(tmp_path):
    text = (MODELS_DIR / "talos.yaml").read_text()
    assert "  head:\n" in text
    path = tmp_path / "talos.yaml"
    path.write_text(text.replace("  head:\n", "  hed:\n"))
    with pytest.raises(SpecError, match=rf"{path}: commands: unknown field 'hed'; valid fields: move, head"):
        load_spec_file(path)
    path.write_text(text.replace("{name: pan, joint: head_2_joint}", "{name: pan, jiont: head_2_joint}"))
    with pytest.raises(SpecError, match=r"talos.yaml: commands.head\[0\]: unknown field 'jiont'"):
        load_spec_file(path)


def test_task_refuses_a_misspelled_item_key(tmp_path, monkeypatch):
    text = (tasks.TASKS_DIR / "toy_storage.yaml").read_text()
    assert "rests_on: low_table" in text
    (tmp_path / "toy_storage.yaml").write_text(text.replace("rests_on: low_table", "rest_on: low_table"))
    monkeypatch.setattr(tasks, "TASKS_DIR", tmp_path)
    tasks.load_task.cache_clear()
    try:
        with pytest.raises(SpecError, match=r"toy_storage.yaml: items\[1\]: unknown field 'rest_on'"):
            tasks.load_task("toy_storage")
        (tmp_path / "toy_storage.yaml").write_text(text.replace("ood: {storage:", "ood: {storag:"))
        tasks.load_task.cache_clear()
        with pytest.raises(SpecError, match="toy_storage.yaml: ood: unknown item 'storag'"):
            tasks.load_task("toy_storage")
    finally:
        tasks.load_task.cache_clear()


def test_scenario_refuses_a_misspelled_segment_key(tmp_path):
    text = (SCENARIOS_DIR / "upper_body.yaml").read_text()
    assert "until: 15.0" in text
    path = tmp_path / "upper_body.yaml"
    path.write_text(text.replace("until: 15.0", "untill: 15.0", 1))
    with pytest.raises(SpecError, match=rf"{path}: commands\[4\]: unknown field 'untill'; valid fields: .*until"):
        load_scenario(str(path))
    with pytest.raises(SpecError, match=r"x.yaml: controller.weights: unknown field 'com_ww'"):
        parse_scenario({"name": "x", "controller": {"weights": {"com_ww": 1.0}}}, "x.yaml")
    with pytest.raises(SpecError, match=r"x.yaml: plant: unknown field 'time_stp'"):
        parse_scenario({"name": "x", "plant": {"time_stp": 0.001}}, "x.yaml")


def test_object_library_refuses_a_misspelled_field(tmp_path, monkeypatch):
    text = scene.OBJECTS_FILE.read_text()
    assert "{shape: sphere, radius: 0.036" in text
    path = tmp_path / "objects.yaml"
    path.write_text(text.replace("{shape: sphere, radius: 0.036", "{shape: sphere, raduis: 0.036"))
    monkeypatch.setattr(scene, "OBJECTS_FILE", path)
    scene.object_library.cache_clear()
    try:
        with pytest.raises(SpecError, match=r"objects.yaml: ball.parts\[0\]: unknown field 'raduis'"):
            scene.object_library()
    finally:
        scene.object_library.cache_clear()


_RECORD = {"a": int}   # a record schema spelled out as a dict


@pytest.mark.parametrize("value, schema, message", [
    ([1.0, 2.0], tuple[float, float, float], "expected a list of 3"),
    ({"a": "x"}, dict[str, float], "a: expected a number, got 'x'"),
    ("south", list[float] | float | int, "expected a list or a number, got 'south'"),
    ([{"b": 1}], list[_RECORD], r"\[0\]: unknown field 'b'; valid fields: a"),
    (True, float, "expected a number, got True"),
])
def test_check_fields_names_the_path(value, schema, message):
    with pytest.raises(SpecError, match=message):
        check_fields(value, schema, "f.yaml")


# ---------------------------------------------------------------- what a file says is what it gives

@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_robot_spec_is_what_the_file_says(robot):
    raw, spec = _raw(ROBOTS[robot]), load_robot_spec(robot)
    assert spec.channels == tuple(CommandChannel(group=g, **c)
                                  for g in COMMAND_GROUPS for c in raw["commands"].get(g, []))
    assert spec.camera == Camera(**raw["camera"]) and spec.feet == {s: Foot(**f) for s, f in raw["feet"].items()}
    grip = {s: Gripper(**{**g, "fingers": tuple(g.get("fingers", ())),
                          "grasp_point": tuple(g.get("grasp_point", (0, 0, 0))),
                          "pad": tuple(g.get("pad", Gripper.pad))}) for s, g in raw["grippers"].items()}
    assert spec.grippers == grip and spec.nominal_posture == raw["nominal_posture"] and spec.hands == raw["hands"]
    assert spec.frames == {n: Frame(**{k: tuple(v) if isinstance(v, list) else v for k, v in f.items()})
                           for n, f in raw.get("frames", {}).items()}


@pytest.mark.parametrize("name", tasks.task_names())
def test_task_is_what_the_file_says(name):
    raw, spec = _raw(tasks.TASKS_DIR / f"{name}.yaml"), tasks.load_task(name)
    assert (spec.name, spec.duration, spec.instructions) == (raw["name"], raw["duration"], tuple(raw["instructions"]))
    assert (spec.target, spec.ood, spec.robot_start) == (raw["target"], raw.get("ood", {}), raw.get("robot_start", {}))
    for items, key in ((spec.items, "items"), (spec.ood_items, "ood_items")):
        assert [(it.name, it.object, it.pose, it.on, it.on_inside) for it in items] == [
            (d["name"], d["object"], d.get("pose", {}), d.get("rests_on"), d.get("inside_of"))
            for d in raw.get(key, [])]


def test_objects_are_what_the_file_says():
    raw, library = _raw(scene.OBJECTS_FILE), scene.object_library()
    assert sorted(library) == sorted(raw)
    for name, d in raw.items():
        m = library[name]
        assert (m.static, m.parts, m.mass, m.surface) == (d.get("static", False), tuple(d.get("parts", ())),
                                                          d.get("mass", 0.0), d.get("surface", 0.0)), name
        assert (m.inside, m.grasp, m.chain) == (d.get("inside"), d.get("grasp", {}), d.get("chain")), name


@pytest.mark.parametrize("robot, name", [(r, n) for r in sorted(ROBOTS) for n in available_scenarios(r)])
def test_scenario_is_what_the_file_says(robot, name):
    raw, s = _raw(scenarios_dir(robot) / f"{name}.yaml"), load_scenario(name, robot)
    assert (s.name, s.robot, s.duration, s.settle_s) == (raw["name"], raw["robot"], raw["duration"], raw["settle_s"])
    assert s.segments == tuple(Segment(**c) for c in raw.get("commands", []))
    assert s.pushes == tuple(Push(**{**p, "force": tuple(p["force"])}) for p in raw.get("pushes", []))
    r = raw.get("random")
    assert s.random == (None if r is None else RandomCommands(**{k: tuple(v) if isinstance(v, list) else v
                                                                 for k, v in r.items()}))


# ---------------------------------------------------------------- plant: and controller: sections

def test_scenario_plant_and_controller_settings_reach_the_built_diagram():
    from haf_drake.sim.closed_loop import build_scenario

    scenario = parse_scenario({"name": "x", "plant": {"time_step": 0.001, "contact_approximation": "sap",
                                                      "gripper_kp": 30.0},
                               "controller": {"weights": {"com_w": 500.0}, "group_weights": {"waist": 5.0},
                                              "joint_speed_max": 1.2}}, "x.yaml")
    assert scenario.time_step == 0.001 and scenario.qp_solver == "osqp"
    station = build_scenario(scenario).station
    plant, config = station.handles.plant, station.controller.config
    assert plant.time_step() == 0.001 and "Sap" in str(plant.get_discrete_contact_approximation())
    joint = load_robot_spec("talos").grippers["left"].joint
    (gripper,) = [plant.get_joint_actuator(k) for k in plant.GetJointActuatorIndices() if
                  plant.get_joint_actuator(k).joint().name() == joint]
    assert gripper.get_controller_gains().p == 30.0
    assert station.controller.qp.w.com_w == 500.0 and config.joint_speed_max == 1.2
    # A map keeps the defaults it does not name (yaml_load_typed's retain_map_defaults).
    assert config.group_weights == {"head": 1.0, "waist": 5.0, "manip": 1.0}
    with pytest.raises(SpecError, match="controller.qp_solver: 'qpoases' is not one of osqp"):
        parse_scenario({"name": "x", "controller": {"qp_solver": "qpoases"}}, "x.yaml")
    with pytest.raises(SpecError, match=r"plant.time_step: -0.001 needs to be > 0"):
        parse_scenario({"name": "x", "plant": {"time_step": -0.001}}, "x.yaml")


def test_each_robot_runs_its_controller_settings_under_a_scenarios_own():
    """ControllerConfig's defaults are Talos's; models/controllers/g1.yaml changes G1's gait; a
    scenario's `controller:` goes on top of its robot's; a station without settings gets its
    robot's."""
    from controllers.controller import ControllerConfig
    from haf_drake.sim.robots import controller_config, controller_overrides
    from haf_drake.sim.station import StationConfig, make_station

    assert controller_config("talos") == ControllerConfig() and controller_overrides("talos") == {}
    g1 = controller_config("g1")
    assert g1.walking.limits.width == _raw(MODELS_DIR / "controllers" / "g1.yaml")["walking"]["limits"]["width"]
    assert g1.walking.timing.double_support == 0.12 and g1.walking.limits.max_turn_out == 0.35  # the rest: defaults
    s = parse_scenario({"name": "x", "robot": "g1", "controller": {"qp_solver": "daqp",
                                                                   "walking": {"timing": {"lift_height": 0.03}}}},
                       "x.yaml")
    assert (s.qp_solver, s.controller.walking.limits.width, s.controller.walking.timing.lift_height,
            s.controller.walking.timing.single_support) == ("daqp", g1.walking.limits.width, 0.03, 0.45)
    assert load_scenario("stand", "g1").controller == g1
    station = make_station(StationConfig(robot="g1"))
    assert station.controller.planner.footsteps.limits == g1.walking.limits
    with pytest.raises(ValueError, match="unknown robot 'atlas'; valid robots: g1, talos"):
        controller_config("atlas")


def test_a_robots_controller_file_refuses_a_misspelled_key(tmp_path, monkeypatch):
    from haf_drake.sim import robots

    (tmp_path / "g1.yaml").write_text("walking: {limits: {widht: 0.2}}\n")
    monkeypatch.setattr(robots, "CONTROLLERS_DIR", tmp_path)
    with pytest.raises(SpecError, match=r"g1.yaml: walking.limits: unknown field 'widht'; valid fields: width,"):
        robots.controller_config("g1")
