"""Robot names -> spec files in models/."""

from __future__ import annotations

from controllers.robot_spec import RobotSpec, load_spec_file

from .paths import MODELS_DIR

ROBOTS = {"talos": MODELS_DIR / "talos.yaml", "g1": MODELS_DIR / "g1.yaml"}
DEFAULT_ROBOT = "talos"


def load_robot_spec(name: str) -> RobotSpec:
    """Load a robot spec by name; an unknown name lists the valid ones."""
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; valid robots: {', '.join(sorted(ROBOTS))}")
    return load_spec_file(ROBOTS[name])


def controller_model(spec: RobotSpec):
    """The controller's Pinocchio model: the prepared URDF with the finger linkage fixed."""
    from controllers.model import RobotModel

    from .urdf_prep import prepare_urdf

    return RobotModel(str(prepare_urdf(spec, variant="pinocchio")), spec)
