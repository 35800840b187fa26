"""Prepare a robot URDF for Drake and Pinocchio: what Drake refuses or cannot draw, and what the
robot spec adds, done once, cached.

  * the spec's `frames:` (sole, camera, grasp frames the URDF lacks) are added first, as
    massless links on fixed joints;
  * mesh collisions are dropped (Drake's convex hulls reject STL) and primitive contact
    geometry is added instead: corner spheres under each sole, a box (the gripper's `pad`) on
    each finger;
  * finger followers move with their gripper's driver joint: the source's `<mimic>` joints,
    fixed there (Talos), become revolute, and the spec's `synergy` joints get a `<mimic>` of the
    driver (G1); Drake couples them (SAP only), so the fingers really close. The Pinocchio
    variant has every follower fixed (the controller commands only the driver);
  * every other non-fixed joint gets a transmission, so every commanded joint is actuated;
  * STL visuals are converted to OBJ in the local cache (Drake's renderer does not draw STL).
Converted meshes keep their robot's licence (Talos: CC BY-NC-ND): they stay in the cache.
"""

from __future__ import annotations

import hashlib
import xml.etree.ElementTree as ET
from pathlib import Path

from controllers.robot_spec import RobotSpec
from policies.atomic import write_atomic

from .paths import cache_dir, example_robot_data_dir

PREP_VERSION = "7"  # bump when the preparation changes, to refresh caches
CONTACT_STIFFNESS = 2.0e5      # N/m per corner sphere
CONTACT_DISSIPATION = 0.01     # s, SAP relaxation-like Hunt-Crossley dissipation
FOOT_FRICTION = 1.0
FINGER_FRICTION = 1.0
DEFAULT_MATERIALS = {
    "LightGrey": "0.7 0.7 0.7 1", "DarkGrey": "0.3 0.3 0.3 1", "Orange": "1.0 0.5 0.1 1",
    "Black": "0.1 0.1 0.1 1", "FlatBlack": "0.1 0.1 0.1 1", "White": "0.95 0.95 0.95 1",
    "Grey": "0.5 0.5 0.5 1", "Red": "0.8 0.1 0.1 1", "Blue": "0.1 0.2 0.8 1",
}


def _mesh_to_obj(mesh_path: Path, out_dir: Path, robots_dir: Path) -> Path:
    """Convert one STL to OBJ under out_dir, keeping its relative layout; reuse when present."""
    try:
        rel = mesh_path.relative_to(robots_dir)
    except ValueError:
        rel = Path(mesh_path.name)
    out = (out_dir / rel).with_suffix(".obj")
    if not out.exists():
        import trimesh

        out.parent.mkdir(parents=True, exist_ok=True)
        mesh = trimesh.load(mesh_path, force="mesh")
        write_atomic(out, lambda tmp: mesh.export(tmp, file_type="obj", include_normals=True), fsync=False)
    return out


def _resolve_mesh(filename: str, robots_dir: Path, urdf_dir: Path) -> Path:
    prefix = "package://example-robot-data/robots/"
    if filename.startswith(prefix):
        return robots_dir / filename[len(prefix):]
    if filename.startswith("package://"):
        # package://<name>/rest: assume a sibling layout under robots_dir
        return robots_dir / filename[len("package://"):].split("/", 1)[1]
    return (urdf_dir / filename).resolve()


def _proximity(friction: float) -> ET.Element:
    props = ET.Element("drake:proximity_properties")
    ET.SubElement(props, "drake:point_contact_stiffness", value=str(CONTACT_STIFFNESS))
    ET.SubElement(props, "drake:hunt_crossley_dissipation", value=str(CONTACT_DISSIPATION))
    ET.SubElement(props, "drake:mu_dynamic", value=str(friction))
    ET.SubElement(props, "drake:mu_static", value=str(friction))
    return props


def _collision(name: str, xyz: tuple[float, ...], geometry: ET.Element, friction: float) -> ET.Element:
    col = ET.Element("collision", name=name)
    ET.SubElement(col, "origin", xyz=" ".join(f"{v:.6f}" for v in xyz), rpy="0 0 0")
    geo = ET.SubElement(col, "geometry")
    geo.append(geometry)
    col.append(_proximity(friction))
    return col


def _add_frames(root: ET.Element, spec: RobotSpec) -> None:
    """The spec's frames as massless links on fixed joints, in the order the spec lists them."""
    links = {link.get("name") for link in root.findall("link")}
    joints = {joint.get("name") for joint in root.findall("joint")}
    for name, frame in spec.frames.items():
        joint_name = f"{name}_joint"
        if name in links or joint_name in joints:
            raise ValueError(f"robot spec frame {name!r}: the URDF already has a link {name!r} "
                             f"or a joint {joint_name!r}")
        if frame.parent not in links:
            raise ValueError(f"robot spec frame {name!r}: parent {frame.parent!r} is not a link of the URDF "
                             "nor a frame listed before it")
        ET.SubElement(root, "link", name=name)
        joint = ET.SubElement(root, "joint", name=joint_name, type="fixed")
        ET.SubElement(joint, "origin", xyz=" ".join(map(str, frame.xyz)), rpy=" ".join(map(str, frame.rpy)))
        ET.SubElement(joint, "parent", link=frame.parent)
        ET.SubElement(joint, "child", link=name)
        links.add(name)
        joints.add(joint_name)


def _synergy_followers(root: ET.Element, spec: RobotSpec) -> dict[str, tuple[str, float]]:
    """follower joint -> (driver joint, multiplier), each checked against the URDF."""
    joints = {joint.get("name"): joint for joint in root.findall("joint")}
    out: dict[str, tuple[str, float]] = {}
    for side, gripper in spec.grippers.items():
        if gripper.synergy and gripper.joint not in joints:
            raise ValueError(f"gripper {side}: driver joint {gripper.joint!r} not in the URDF")
        for name, multiplier in gripper.synergy.items():
            joint = joints.get(name)
            if joint is None or joint.get("type") == "fixed" or joint.find("mimic") is not None:
                raise ValueError(f"gripper {side}: synergy joint {name!r} is not a moving joint of the URDF "
                                 "without a <mimic>")
            if name in out:
                raise ValueError(f"gripper {side}: synergy joint {name!r} already follows {out[name][0]!r}")
            out[name] = (gripper.joint, multiplier)
    return out


def _sole_offset(root: ET.Element, spec: RobotSpec, side: str) -> tuple[float, float, float]:
    """Position of the sole frame in its parent (foot) body, from the fixed joint."""
    foot = spec.feet[side]
    for joint in root.iter("joint"):
        child = joint.find("child")
        if child is not None and child.get("link") == foot.sole_frame:
            parent = joint.find("parent").get("link")
            if parent != foot.body:
                raise ValueError(f"sole frame {foot.sole_frame} is attached to {parent}, not {foot.body}")
            origin = joint.find("origin")
            return tuple(float(v) for v in origin.get("xyz", "0 0 0").split())
    raise ValueError(f"sole frame {foot.sole_frame!r} not found in the URDF")


def cache_key(src: Path, spec: RobotSpec, convert_meshes: bool, variant: str) -> str:
    """What a prepared URDF is made from: this code's version, the whole source file, the spec
    and the options."""
    digest = hashlib.sha1(src.read_bytes()).hexdigest()
    return hashlib.sha1(f"{PREP_VERSION}|{digest}|{spec}|{convert_meshes}|{variant}".encode()).hexdigest()[:12]


def prepare_urdf(spec: RobotSpec, *, convert_meshes: bool = True, variant: str = "drake") -> Path:
    """Return the path of a prepared URDF for `spec`, building it (and its OBJ meshes) once.

    `variant="drake"` has the moving finger linkage (mimic followers); `variant="pinocchio"` has
    the same bodies with those followers fixed, which is the model the controller uses.
    """
    if variant not in ("drake", "pinocchio"):
        raise ValueError(f"unknown URDF variant {variant!r}; valid: drake, pinocchio")
    robots_dir = example_robot_data_dir()
    src = robots_dir / spec.urdf
    if not src.exists():
        raise FileNotFoundError(f"robot spec {spec.name!r} names {spec.urdf}, not found under {robots_dir}")
    key = cache_key(src, spec, convert_meshes, variant)
    out_dir = cache_dir() / "robots" / spec.name
    out = out_dir / f"{spec.name}_{variant}_{key}.urdf"
    if out.exists():
        return out

    ET.register_namespace("drake", "http://drake.mit.edu")
    tree = ET.parse(src)
    root = tree.getroot()
    root.set("xmlns:drake", "http://drake.mit.edu")

    for tag in ("gazebo", "transmission"):
        for el in list(root.findall(tag)):
            root.remove(el)
    _add_frames(root, spec)
    defined = {m.get("name") for m in root.findall("material")}
    for name, rgba in DEFAULT_MATERIALS.items():
        if name not in defined:
            mat = ET.Element("material", name=name)
            ET.SubElement(mat, "color", rgba=rgba)
            root.insert(0, mat)

    mesh_dir = out_dir / "meshes"
    links = {link.get("name"): link for link in root.findall("link")}
    for link in links.values():
        for col in list(link.findall("collision")):
            link.remove(col)
        for vis in link.findall("visual"):
            mesh = vis.find("geometry/mesh")
            if mesh is None:
                continue
            path = _resolve_mesh(mesh.get("filename"), robots_dir, src.parent)
            if convert_meshes and path.suffix.lower() == ".stl":
                path = _mesh_to_obj(path, mesh_dir, robots_dir)
            mesh.set("filename", str(path))

    efforts = {g.joint: g.effort for g in spec.grippers.values() if g.effort is not None}
    followers = _synergy_followers(root, spec)
    for joint in root.findall("joint"):
        limit = joint.find("limit")
        if joint.get("name") in efforts and limit is not None:
            limit.set("effort", str(efforts[joint.get("name")]))
        dynamics = joint.find("dynamics")
        if dynamics is not None and "friction" in dynamics.attrib:
            del dynamics.attrib["friction"]  # Drake models no joint friction; keep both models alike
        if joint.get("name") in followers:
            driver, multiplier = followers[joint.get("name")]
            if variant == "drake":
                ET.SubElement(joint, "mimic", joint=driver, multiplier=str(multiplier), offset="0")
            else:
                joint.set("type", "fixed")
        mimic = joint.find("mimic")
        if mimic is not None and joint.get("type") == "fixed":
            if variant == "drake":
                joint.set("type", "revolute")   # a passive follower: coupled, not actuated
                continue
            joint.remove(mimic)
        if joint.get("type") != "fixed" and mimic is None:
            name = joint.get("name")
            trans = ET.SubElement(root, "transmission", name=f"{name}_trans")
            ET.SubElement(trans, "type").text = "transmission_interface/SimpleTransmission"
            ET.SubElement(ET.SubElement(trans, "joint", name=name), "hardwareInterface").text = "EffortJointInterface"
            act = ET.SubElement(trans, "actuator", name=f"{name}_motor")
            ET.SubElement(act, "mechanicalReduction").text = "1"

    r = spec.foot_contact_radius
    for side, foot in spec.feet.items():
        sx, sy, sz = _sole_offset(root, spec, side)
        for k, (cx, cy, _) in enumerate(spec.foot_corners()):
            sphere = ET.Element("sphere", radius=str(r))
            corner = (sx + cx, sy + cy, sz + r)
            links[foot.body].append(_collision(f"{side}_sole_corner_{k}", corner, sphere, FOOT_FRICTION))
    for side, gripper in spec.grippers.items():
        for finger in gripper.fingers:
            if finger not in links:
                raise ValueError(f"gripper {side}: finger link {finger!r} not in the URDF")
            inertial = links[finger].find("inertial/origin")
            xyz = tuple(float(v) for v in inertial.get("xyz", "0 0 0").split()) if inertial is not None else (0, 0, 0)
            box = ET.Element("box", size=" ".join(str(v) for v in gripper.pad))
            links[finger].append(_collision(f"{finger}_pad", xyz, box, FINGER_FRICTION))

    out_dir.mkdir(parents=True, exist_ok=True)
    write_atomic(out, lambda tmp: tree.write(tmp, encoding="unicode", xml_declaration=True), fsync=False)
    return out
