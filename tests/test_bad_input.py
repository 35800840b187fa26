"""Bad input gets a clear error naming what is wrong, never a crash inside the plant."""

import pytest
import yaml

from controllers.robot_spec import SpecError, load_spec_file
from haf_drake.cli import main
from haf_drake.sim.paths import MODELS_DIR
from haf_drake.sim.scenario import CommandScript, load_scenario, parse_scenario


def test_unknown_scenario_lists_the_valid_ones(capsys):
    assert main(["sim", "--scenario", "moonwalk"]) == 2
    err = capsys.readouterr().err
    assert "moonwalk" in err and "stand_push" in err and "upper_body" in err


def test_each_robot_has_its_scenarios_and_an_unknown_one_lists_them(capsys):
    """Talos's scenarios live in models/scenarios/, G1's under models/scenarios/g1/ by the same
    names; a name picks the robot's own file, written for that robot."""
    from haf_drake.sim.robots import ROBOTS
    from haf_drake.sim.scenario import available_scenarios

    for robot in ROBOTS:
        names = available_scenarios(robot)
        assert {"stand", "stand_push", "upper_body", "walk_forward", "walk_side", "turn",
                "random_commands"} <= set(names)
        assert all(load_scenario(n, robot).robot == robot for n in names)
    assert main(["sim", "--robot", "g1", "--scenario", "walk_carry"]) == 2
    err = capsys.readouterr().err
    assert "walk_carry" in err and "for robot g1" in err and "random_commands" in err


def test_unknown_robot_lists_the_valid_ones(capsys):
    assert main(["sim", "--robot", "atlas", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "atlas" in err and "talos" in err


@pytest.mark.parametrize("data, field", [
    ({"name": "x", "duration": "long"}, "duration"),
    ({"name": "x", "commands": [{"channel": "head.pan", "kind": "wiggle", "t": 1}]}, "kind"),
    ({"name": "x", "commands": [{"channel": "head.pan", "kind": "ramp", "t": 1, "value": 0.1}]}, "until"),
    ({"name": "x", "pushes": [{"t": 1, "duration": 0.2, "force": [1, 2]}]}, "force"),
    ({"name": "x", "speed": 3}, "speed"),
    ({"duration": 3}, "name"),
])
def test_malformed_scenario_names_the_field(data, field):
    with pytest.raises(SpecError, match=field):
        parse_scenario(data, "bad.yaml")


def test_invalid_yaml_and_unknown_channel(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(SpecError, match="not valid YAML"):
        load_scenario(str(bad))
    scenario = parse_scenario({"name": "x", "commands": [{"channel": "head.roll", "kind": "step", "t": 1, "value": 0}]},
                              "x.yaml")
    from controllers.command import CommandLayout
    from haf_drake.sim.robots import controller_model, load_robot_spec

    spec = load_robot_spec("talos")
    layout = CommandLayout.for_robot(controller_model(spec))
    with pytest.raises(SpecError, match="head.roll.*head.pan"):
        CommandScript(scenario, layout)


def test_malformed_robot_spec_names_the_field(tmp_path):
    data = yaml.safe_load((MODELS_DIR / "talos.yaml").read_text())
    del data["camera"]["frame"]
    path = tmp_path / "talos.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(SpecError, match="camera.*frame"):
        load_spec_file(path)
    data = yaml.safe_load((MODELS_DIR / "talos.yaml").read_text())
    data["nominal_posture"]["head_1_joint"] = "up"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(SpecError, match="nominal_posture.head_1_joint"):
        load_spec_file(path)


def test_cli_unknown_task_lists_valid(capsys):
    from haf_drake.cli import main

    assert main(["sim", "--task", "dishes"]) == 2
    err = capsys.readouterr().err
    assert "unknown task 'dishes'" in err and "toy_storage" in err
    assert main(["eval", "--tasks", "toy_storage,dishes", "--seeds", "1"]) == 2
    assert "valid: ball_tossing" in capsys.readouterr().err


def test_malformed_task_file_names_the_field(tmp_path, monkeypatch):
    import haf_drake.tasks.specs as tasks

    (tmp_path / "broken.yaml").write_text("name: broken\nduration: 5\ninstructions: [x]\ntarget: {}\n")
    monkeypatch.setattr(tasks, "TASKS_DIR", tmp_path)
    tasks.load_task.cache_clear()
    with pytest.raises(SpecError, match="missing field `items`"):
        tasks.load_task("broken")
    (tmp_path / "broken2.yaml").write_text(
        "name: b\nduration: 5\ninstructions: [x]\ntarget: {}\nitems:\n  - {name: a, object: sofa}\n")
    with pytest.raises(SpecError, match="unknown object 'sofa'; valid: .*table"):
        tasks.load_task("broken2")
    tasks.load_task.cache_clear()
