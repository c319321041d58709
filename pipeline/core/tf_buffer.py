"""A TF buffer: the transform tree of a recording, resolved into one world frame.

Edges ``parent -> child`` come from ``/tf`` (time-varying, interpolated at the query stamps) and
``/tf_static`` (constant). :meth:`TfBuffer.chain` composes world <- frame at many stamps at once;
it raises :class:`TfError` for a frame that never reaches the world frame and for a cycle, and
records which TF messages it used (so that ingest can account for every message).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pipeline.core import transforms as tf
from pipeline.errors import PipelineError

__all__ = ["TfBuffer", "TfError"]

IDENTITY = (0.0, 0.0, 0.0, 1.0)


class TfError(PipelineError, ValueError):
    """A TF tree that cannot give the transform asked for."""


@dataclass
class _Edge:
    parent: str
    static: bool
    times: list[int] = field(default_factory=list)
    t: list[tuple[float, ...]] = field(default_factory=list)
    q: list[tuple[float, ...]] = field(default_factory=list)
    msg_index: list[int] = field(default_factory=list)
    arrays: tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]] | None = None

    def sorted(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """Samples sorted by stamp: stamps (ns), translations ``(k, 3)``, unit quaternions ``(k, 4)``, message
        indices; built once, after reading (several roles share edges)."""
        if self.arrays is None:
            times = np.asarray(self.times, dtype=np.int64)
            order = np.argsort(times, kind="stable")
            self.arrays = (
                times[order],
                np.asarray(self.t, dtype=np.float64).reshape(-1, 3)[order],
                tf.normalize(np.asarray(self.q, dtype=np.float64).reshape(-1, 4)[order]),
                np.asarray(self.msg_index, dtype=np.int64)[order],
            )
        return self.arrays


class TfBuffer:
    """Transforms ``parent -> child`` collected while reading, queried after.

    Parameters
    ----------
    world : str
        The frame everything is resolved into.
    """

    def __init__(self, world: str) -> None:
        self.world = world
        self.edges: dict[str, _Edge] = {}
        self.used: set[int] = set()
        self.rejected: dict[str, str] = {}
        """Frames with at least one transform refused (not finite, or not a rotation), with the reason."""

    def add(
        self,
        parent: str,
        child: str,
        stamp_ns: int,
        xyz: tuple[float, ...],
        xyzw: tuple[float, ...] | None,
        static: bool,
        msg_index: int,
    ) -> bool:
        """One transform of message ``msg_index`` (frame names without a leading '/'); False, and nothing
        added, for a translation that is not finite or a rotation that is not a unit quaternion."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        q = IDENTITY if xyzw is None else xyzw
        if not all(np.isfinite(xyz)):
            self.rejected.setdefault(child, "its translation is not finite")
            return False
        if not bool(tf.valid_rotation(q)):
            self.rejected.setdefault(child, f"its rotation has norm {float(np.linalg.norm(q)):.3g}, not 1")
            return False
        edge = self.edges.get(child)
        if edge is None:
            edge = self.edges[child] = _Edge(parent, static)
        elif edge.parent != parent:
            raise TfError(f"TF frame '{child}' has two parents, '{edge.parent}' and '{parent}'")
        edge.arrays = None
        edge.times.append(stamp_ns)
        edge.t.append(xyz)
        edge.q.append(q)
        edge.msg_index.append(msg_index)
        return True

    def __contains__(self, frame: str) -> bool:
        return frame in self.edges

    def frames(self) -> list[str]:
        return sorted(self.edges)

    def chain(
        self, frame: str, at: NDArray[np.int64], child: str | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
        """world <- ``frame`` at stamps ``at (n,)`` ns: translations ``(n, 3)``, quaternions ``(n, 4)`` and
        ``(n,)`` True where every moving edge on the way covers the stamp. ``child`` names the frame
        below ``frame`` in error messages."""
        t = np.zeros((len(at), 3))
        q = np.tile(np.array(IDENTITY), (len(at), 1))
        valid = np.ones(len(at), dtype=bool)
        seen = [child, frame] if child else [frame]
        while frame != self.world:
            if frame not in self.edges and frame in self.rejected:
                raise TfError(f"TF frame '{frame}' has no usable transform: {self.rejected[frame]}")
            if frame not in self.edges:
                raise TfError(
                    f"TF frame '{seen[0]}' never connects to world frame '{self.world}' "
                    f"(its chain {' -> '.join(seen)} ends at '{frame}')"
                )
            e = self.edges[frame]
            times, et, eq, idx = e.sorted()
            if e.static:
                pt, pq, ok = et[-1:].repeat(len(at), 0), eq[-1:].repeat(len(at), 0), np.ones(len(at), bool)
                self.used.add(int(idx[-1]))
            else:
                pt, pq, ok = tf.interpolate(times, et, eq, at)
                near = np.clip(np.searchsorted(times, at), 0, len(idx) - 1)
                self.used.update(int(v) for v in np.unique(idx[near]))
            t, q = tf.compose(pt, pq, t, q)
            valid &= ok
            frame = e.parent
            if frame in seen:
                raise TfError(f"TF tree has a cycle through '{frame}'")
            seen.append(frame)
        return t, q, valid

    def track(
        self, child: str
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
        """The pose of frame ``child`` in world over time: stamps (ns), positions ``(k, 3)``, quaternions
        ``(k, 4)``, the message index of each sample and ``(k,)`` True where the chain covers it.

        A static frame moves with its nearest moving ancestor: it is sampled at that one's stamps."""
        if child not in self.edges and child in self.rejected:
            raise TfError(f"TF child frame '{child}' has no usable transform: {self.rejected[child]}")
        if child not in self.edges:
            raise TfError(f"TF child frame '{child}' is not in the file (frames: {', '.join(self.frames()) or 'none'})")
        edge = self.edges[child]
        stamps, et, eq, msg_idx = edge.sorted()
        if edge.static:
            self.used.update(int(v) for v in msg_idx)
            anc = edge.parent
            while anc in self.edges and self.edges[anc].static:
                anc = self.edges[anc].parent
            if anc in self.edges:
                stamps, _, _, msg_idx = self.edges[anc].sorted()
                et, eq = np.repeat(et[-1:], len(stamps), 0), np.repeat(eq[-1:], len(stamps), 0)
        pt, pq, ok = self.chain(edge.parent, stamps, child)
        wt, wq = tf.compose(pt, pq, et, eq)
        self.used.update(int(v) for v in msg_idx[ok])
        return stamps, wt, wq, msg_idx, ok
