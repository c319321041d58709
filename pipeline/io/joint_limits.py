"""ros2_control's ``joint_limits.yaml``: per joint ``has_velocity_limits``/``max_velocity``,
``has_acceleration_limits``/``max_acceleration``, ``has_jerk_limits``/``max_jerk`` (rad/s, rad/s^2,
rad/s^3), under a top-level ``joint_limits`` (or a ROS 2 parameter file's ``ros__parameters``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import PipelineError

__all__ = ["JointLimits", "JointLimitsError", "read_joint_limits"]


class JointLimitsError(PipelineError, ValueError):
    """A joint limits file that cannot be used."""


@dataclass(frozen=True)
class JointLimits:
    """Per joint in the arm's order: ``(J,)`` arrays, NaN where the file gives no such limit."""

    velocity: NDArray[np.float64]
    acceleration: NDArray[np.float64]
    jerk: NDArray[np.float64]


MAX_LIMITS_BYTES = 1 << 20
"""A joint_limits.yaml is a few KiB."""


def read_joint_limits(path: Path, joint_names: list[str]) -> JointLimits:
    """The limits of ``joint_names`` in ``path``; a joint the file does not list has none (NaN)."""
    import yaml

    path = Path(path)
    try:
        if path.is_file() and path.stat().st_size > MAX_LIMITS_BYTES:
            raise JointLimitsError(f"{path}: larger than {MAX_LIMITS_BYTES // 1024} KiB: not a joint_limits.yaml")
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise JointLimitsError(f"{path}: cannot read the joint limits ({exc.strerror})") from None
    except (UnicodeDecodeError, yaml.YAMLError) as exc:
        raise JointLimitsError(f"{path}: not a YAML file ({str(exc).splitlines()[0][:80]})") from None
    except RecursionError:
        raise JointLimitsError(f"{path}: nested too deeply to be a joint_limits.yaml") from None
    table = _limits_table(doc)
    if table is None:
        raise JointLimitsError(f"{path}: no joint_limits table (ros2_control's joint_limits.yaml format)")
    unknown = [n for n in table if n not in joint_names]
    if unknown and not any(n in table for n in joint_names):
        raise JointLimitsError(f"{path}: lists joints {', '.join(map(str, unknown[:4]))}, none of the arm's")
    out = {k: np.full(len(joint_names), np.nan) for k in ("velocity", "acceleration", "jerk")}
    for j, name in enumerate(joint_names):
        spec = table.get(name)
        if spec is None:
            continue
        if not isinstance(spec, dict):
            raise JointLimitsError(f"{path}: joint_limits.{name} must be a table")
        for kind in out:
            if spec.get(f"has_{kind}_limits") is True:
                value = spec.get(f"max_{kind}")
                if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < 1e6:
                    raise JointLimitsError(f"{path}: joint_limits.{name}.max_{kind} must be a positive number")
                out[kind][j] = float(value)
    return JointLimits(out["velocity"], out["acceleration"], out["jerk"])


def _limits_table(doc: object) -> dict[str, object] | None:
    if not isinstance(doc, dict):
        return None
    if isinstance(doc.get("joint_limits"), dict):
        return doc["joint_limits"]
    for value in doc.values():  # a parameter file: node: {ros__parameters: {joint_limits: ...}}
        if isinstance(value, dict) and isinstance(value.get("ros__parameters"), dict):
            found = _limits_table(value["ros__parameters"])
            if found is not None:
                return found
    return None
