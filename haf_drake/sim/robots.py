"""Robot names -> spec files in models/, and each robot's controller settings."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from controllers.robot_spec import RobotSpec, load_spec_file
from controllers.strict_yaml import SpecError, check_fields, read_yaml

from .paths import CONTROLLERS_DIR, MODELS_DIR

if TYPE_CHECKING:
    from controllers.controller import ControllerConfig

ROBOTS = {"talos": MODELS_DIR / "talos.yaml", "g1": MODELS_DIR / "g1.yaml"}
DEFAULT_ROBOT = "talos"


def load_robot_spec(name: str) -> RobotSpec:
    """Load a robot spec by name; an unknown name lists the valid ones."""
    return load_spec_file(ROBOTS[check_robot(name)])


def check_robot(name: str) -> str:
    """`name` if it is a registered robot; otherwise a ValueError listing the valid ones."""
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; valid robots: {', '.join(sorted(ROBOTS))}")
    return name


def controller_overrides(name: str) -> dict[str, Any]:
    """models/controllers/<name>.yaml as parsed YAML (checked against ControllerConfig): the
    robot's departures from ControllerConfig's defaults, which are tuned on Talos; {} if none."""
    from controllers.controller import ControllerConfig

    path = CONTROLLERS_DIR / f"{check_robot(name)}.yaml"
    if not path.exists():
        return {}
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise SpecError(f"{path}: a controller file must hold a mapping of ControllerConfig fields")
    check_fields(data, ControllerConfig, str(path))
    return data


def merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`over` on top of `base`, mapping by mapping (parsed YAML)."""
    out = dict(base)
    for key, value in over.items():
        out[key] = merged(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out


def controller_config(name: str, overrides: dict[str, Any] | None = None, where: str = "") -> ControllerConfig:
    """The whole-body controller settings of robot `name`: ControllerConfig's defaults, then the
    robot's file (`controller_overrides`), then `overrides` (parsed YAML, e.g. a scenario's
    `controller:` section, named by `where` in errors)."""
    from controllers.controller import ControllerConfig

    from .typed_yaml import load_typed

    data = merged(controller_overrides(name), overrides or {})
    return load_typed(ControllerConfig, data, where or str(CONTROLLERS_DIR / f"{name}.yaml")) if data \
        else ControllerConfig()


def controller_model(spec: RobotSpec):
    """The controller's Pinocchio model: the prepared URDF with the finger linkage fixed."""
    from controllers.model import RobotModel

    from .urdf_prep import prepare_urdf

    return RobotModel(str(prepare_urdf(spec, variant="pinocchio")), spec)
