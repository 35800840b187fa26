"""URDF preparation on a small synthetic robot: the spec's frames are added, a gripper's synergy
makes coupled followers in the Drake variant and fixed joints in the Pinocchio variant, and each
gripper's fingers get its pad size. Misnamed frames and joints are refused."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from controllers.robot_spec import parse_spec
from haf_drake.sim.urdf_prep import prepare_urdf

INERTIAL = ("<inertial><origin xyz='0.01 0 0'/><mass value='{m}'/>"
            "<inertia ixx='0.01' iyy='0.01' izz='0.01' ixy='0' ixz='0' iyz='0'/></inertial>")
# joint: (parent, child, xyz)
JOINTS = {"l_hip": ("base", "l_foot", "0 0.1 -0.5"), "r_hip": ("base", "r_foot", "0 -0.1 -0.5"),
          "wrist": ("base", "palm", "0.3 0 0"), "drive_joint": ("palm", "f0", "0.05 0 0"),
          "follow_joint": ("f0", "f1", "0.03 0 0"), "hold_joint": ("palm", "t0", "0.02 0 0"),
          "thumb_joint": ("t0", "t1", "0.02 0 0")}
FOLLOWERS = {"follow_joint": 1.5, "hold_joint": 0.0, "thumb_joint": -0.5}


def _urdf() -> str:
    links = "".join(f"<link name='{n}'>{INERTIAL.format(m=5 if n == 'base' else 0.2)}</link>"
                    for n in ["base", *(c for _, c, _ in JOINTS.values())])
    joints = "".join(f"<joint name='{j}' type='revolute'><parent link='{p}'/><child link='{c}'/>"
                     f"<origin xyz='{xyz}'/><axis xyz='0 0 1'/>"
                     "<limit lower='-1' upper='1' effort='10' velocity='5'/></joint>"
                     for j, (p, c, xyz) in JOINTS.items())
    return f"<robot name='toy'>{links}{joints}</robot>"


def _spec(tmp_path, **change):
    urdf = tmp_path / "toy.urdf"
    urdf.write_text(_urdf())
    data = {
        "name": "toy", "urdf": str(urdf), "base_body": "base", "torso_body": "base", "head_body": "base",
        "camera": {"frame": "grasp_tip"},
        "frames": {"l_sole": {"parent": "l_foot", "xyz": [0.02, 0, -0.03]}, "r_sole": {"parent": "r_foot"},
                   "grasp": {"parent": "palm", "rpy": [0, -1.5, 0]},
                   "grasp_tip": {"parent": "grasp", "xyz": [0, 0, 0.1]}},
        "feet": {"left": {"body": "l_foot", "sole_frame": "l_sole"},
                 "right": {"body": "r_foot", "sole_frame": "r_sole"}},
        "foot_half_size": [0.1, 0.05], "hands": {"left": "palm"},
        "grippers": {"left": {"joint": "drive_joint", "open": 0.0, "closed": -1.0, "fingers": ["f1", "t1"],
                              "frame": "grasp", "synergy": dict(FOLLOWERS), "pad": [0.04, 0.01, 0.02]}},
        "nominal_posture": {}, "commands": {"move": [], "waist": [], "manip": []},
    }
    data.update(change)
    return parse_spec(data, "toy.yaml")


@pytest.fixture
def prepared(tmp_path, monkeypatch):
    monkeypatch.setenv("HAF_DRAKE_CACHE", str(tmp_path / "cache"))
    spec = _spec(tmp_path)
    return spec, {v: prepare_urdf(spec, convert_meshes=False, variant=v) for v in ("drake", "pinocchio")}


def test_frames_synergy_and_pads_in_both_variants(prepared):
    spec, paths = prepared
    for variant, path in paths.items():
        root = ET.parse(path).getroot()
        joints = {j.get("name"): j for j in root.findall("joint")}
        sole = joints["l_sole_joint"]
        assert sole.get("type") == "fixed" and sole.find("child").get("link") == "l_sole"
        assert (sole.find("parent").get("link"), sole.find("origin").get("xyz")) == ("l_foot", "0.02 0.0 -0.03")
        assert joints["grasp_tip_joint"].find("parent").get("link") == "grasp"
        transmitted = {t.find("joint").get("name") for t in root.findall("transmission")}
        assert transmitted == {"l_hip", "r_hip", "wrist", "drive_joint"}
        for name, multiplier in FOLLOWERS.items():
            mimic = joints[name].find("mimic")
            if variant == "drake":
                assert joints[name].get("type") == "revolute"
                assert (mimic.get("joint"), float(mimic.get("multiplier")), mimic.get("offset")) == (
                    "drive_joint", multiplier, "0")
            else:
                assert joints[name].get("type") == "fixed" and mimic is None
        links = {link.get("name"): link for link in root.findall("link")}
        for finger in ("f1", "t1"):
            (pad,) = links[finger].findall("collision")
            assert pad.find("geometry/box").get("size") == "0.04 0.01 0.02"
        corners = links["l_foot"].findall("collision")
        assert len(corners) == 4 and {c.find("origin").get("xyz").split()[2] for c in corners} == {"-0.025000"}


def test_both_variants_load_and_agree(prepared):
    """Drake couples the three followers to the driver and actuates only the others; Pinocchio
    has the followers fixed; the added frames are where the spec puts them in both."""
    import pinocchio as pin
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.systems.framework import DiagramBuilder

    spec, paths = prepared
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.002, discrete_contact_approximation="sap"),
                                 DiagramBuilder())
    Parser(plant).AddModels(str(paths["drake"]))
    plant.Finalize()
    assert plant.num_actuators() == 4 and plant.num_constraints() == 3
    model = pin.buildModelFromUrdf(str(paths["pinocchio"]), pin.JointModelFreeFlyer())
    assert model.nv == 6 + 4
    data = model.createData()
    pin.framesForwardKinematics(model, data, pin.neutral(model))
    context = plant.CreateDefaultContext()
    for name in ("l_sole", "r_sole", "grasp", "grasp_tip"):
        X_drake = plant.GetFrameByName(name).CalcPoseInWorld(context).GetAsMatrix4()
        assert np.allclose(X_drake, data.oMf[model.getFrameId(name)].homogeneous, atol=1e-12), name


@pytest.mark.parametrize("change, message", [
    ({"frames": {"palm": {"parent": "base"}}}, r"frame 'palm': the URDF already has a link 'palm'"),
    ({"frames": {"tip": {"parent": "tip_parent"}, "tip_parent": {"parent": "base"}}},
     r"frame 'tip': parent 'tip_parent' is not a link of the URDF nor a frame listed before it"),
    ({"grippers": {"left": {"joint": "drive_joint", "open": 0, "closed": -1, "synergy": {"fingr_joint": 1.0}}}},
     r"synergy joint 'fingr_joint' is not a moving joint"),
    ({"grippers": {"left": {"joint": "drve_joint", "open": 0, "closed": -1, "synergy": {"follow_joint": 1.0}}}},
     r"driver joint 'drve_joint' not in the URDF"),
    ({"grippers": {"left": {"joint": "drive_joint", "open": 0, "closed": -1, "synergy": {"follow_joint": 1.0}},
                   "right": {"joint": "wrist", "open": 0, "closed": -1, "synergy": {"follow_joint": 1.0}}}},
     r"synergy joint 'follow_joint' already follows 'drive_joint'"),
])
def test_a_misnamed_frame_or_joint_is_refused(tmp_path, monkeypatch, change, message):
    monkeypatch.setenv("HAF_DRAKE_CACHE", str(tmp_path / "cache"))
    with pytest.raises(ValueError, match=message):
        prepare_urdf(_spec(tmp_path, **change), convert_meshes=False)
