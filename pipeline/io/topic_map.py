"""Topic maps: which topic (and TF child frame) of a recording carries which role (TOML)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import PipelineError

__all__ = ["ROLES", "RoleSpec", "TopicMap", "TopicMapError"]

ROLES = ("hand", "ball", "target", "joints", "release")
POSITION_ROLES = ("hand", "ball", "target")
TIME_SOURCES = ("header", "log")


class TopicMapError(PipelineError, ValueError):
    """A topic map that cannot be used."""


@dataclass(frozen=True)
class RoleSpec:
    """One role: its ``topic``, the TF ``child_frame`` when the topic is TF, and the ``time`` source
    (``header`` stamps, the default, or ``log`` times)."""

    role: str
    topic: str
    child_frame: str | None = None
    time: str | None = None


@dataclass(frozen=True)
class TopicMap:
    """The roles of a recording, resolved into ``world_frame``."""

    world_frame: str
    roles: dict[str, RoleSpec]

    @staticmethod
    def load(path: Path) -> TopicMap:
        """Read and check a TOML topic map; errors name the file."""
        try:
            text = Path(path).read_bytes().decode("utf-8")
        except FileNotFoundError:
            raise TopicMapError(f"{path}: topic map not found") from None
        except OSError as exc:
            raise TopicMapError(f"{path}: cannot read the topic map ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise TopicMapError(f"{path}: the topic map is not UTF-8 text") from None
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise TopicMapError(f"{path}: not valid TOML ({exc})") from exc
        return TopicMap.from_dict(doc, str(path))

    @staticmethod
    def from_dict(doc: dict[str, object], where: str = "topic map") -> TopicMap:
        world = doc.get("world_frame", "world")
        if not isinstance(world, str) or not world.strip("/"):
            raise TopicMapError(f"{where}: world_frame must be a frame name")
        unknown = [k for k in doc if k not in (*ROLES, "world_frame", "time")]
        if unknown:
            raise TopicMapError(
                f"{where}: unknown key(s) {', '.join(unknown)}; the keys are world_frame, time and the roles "
                f"{', '.join(ROLES)} (each a table: [hand] topic = ...)"
            )
        default_time = doc.get("time")
        if default_time is not None and default_time not in TIME_SOURCES:
            raise TopicMapError(f'{where}: time must be "header" or "log", got {default_time!r}')
        roles = {role: _role(role, doc[role], where, default_time) for role in ROLES if role in doc}
        if "hand" not in roles:
            raise TopicMapError(f"{where}: the role [hand] is required")
        return TopicMap(world.lstrip("/"), roles)

    def to_dict(self) -> dict[str, object]:
        out: dict[str, object] = {"world_frame": self.world_frame}
        for r in self.roles.values():
            out[r.role] = {k: v for k, v in (("topic", r.topic), ("child_frame", r.child_frame), ("time", r.time)) if v}
        return out


def _role(role: str, spec: object, where: str, default_time: object = None) -> RoleSpec:
    if not isinstance(spec, dict) or not isinstance(spec.get("topic"), str) or not spec["topic"]:
        raise TopicMapError(f'{where}: [{role}] needs topic = "/some/topic"')
    extra = set(spec) - {"topic", "child_frame", "time"}
    if extra:
        raise TopicMapError(f"{where}: [{role}] has unknown key(s) {', '.join(sorted(extra))}")
    time = spec.get("time", default_time)
    if time is not None and time not in TIME_SOURCES:
        raise TopicMapError(f'{where}: [{role}] time must be "header" or "log", got {time!r}')
    child = spec.get("child_frame")
    if child is not None and (not isinstance(child, str) or not child.strip("/")):
        raise TopicMapError(f"{where}: [{role}] child_frame must be a frame name, got {child!r}")
    return RoleSpec(role, spec["topic"], child.lstrip("/") if child else None, time)
