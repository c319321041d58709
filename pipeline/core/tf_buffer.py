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


MAX_CHAIN = 10_000
"""Deepest TF chain followed to the world frame (a robot has tens of frames)."""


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
    blocks: list[tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]] = field(
        default_factory=list
    )
    """Samples added in bulk (:meth:`TfBuffer.add_many`): stamps, translations, quaternions, message indices."""
    arrays: tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]] | None = None
    invalid: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Message indices of the samples refused: translation not finite, or rotation not a unit quaternion."""
    reason: str = ""

    def sorted(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """The usable samples sorted by stamp: stamps (ns), translations ``(k, 3)``, unit quaternions
        ``(k, 4)``, message indices; built once, after reading (several roles share edges). Samples whose
        translation is not finite or whose rotation is not a unit quaternion are refused (``invalid``)."""
        if self.arrays is None:
            times = np.concatenate([np.asarray(self.times, dtype=np.int64), *(b[0] for b in self.blocks)])
            t = np.concatenate([np.asarray(self.t, dtype=np.float64).reshape(-1, 3), *(b[1] for b in self.blocks)])
            q = np.concatenate([np.asarray(self.q, dtype=np.float64).reshape(-1, 4), *(b[2] for b in self.blocks)])
            idx = np.concatenate([np.asarray(self.msg_index, dtype=np.int64), *(b[3] for b in self.blocks)])
            good = tf.valid_position(t) & tf.valid_rotation(q)
            if not good.all():
                bad = int(np.nonzero(~good)[0][0])
                with np.errstate(over="ignore", invalid="ignore"):
                    norm = float(np.linalg.norm(q[bad]))
                self.reason = (
                    f"its translation is not finite or beyond {tf.MAX_DISTANCE_M:g} m"
                    if not tf.valid_position(t[bad])
                    else f"its rotation has norm {norm:.3g}, not 1"
                )
                self.invalid = idx[~good]
            order = np.lexsort((idx[good], times[good]))  # ties in message order, however they were added
            self.arrays = (times[good][order], t[good][order], tf.normalize(q[good][order]), idx[good][order])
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

    def add(
        self,
        parent: str,
        child: str,
        stamp_ns: int,
        xyz: tuple[float, ...],
        xyzw: tuple[float, ...] | None,
        static: bool,
        msg_index: int,
    ) -> None:
        """One transform of message ``msg_index`` (frame names without a leading '/'). Values are checked
        in bulk when the edge is first queried (:meth:`_Edge.sorted`)."""
        q = IDENTITY if xyzw is None else xyzw
        edge = self._edge(parent, child, static)
        edge.times.append(stamp_ns)
        edge.t.append(xyz)
        edge.q.append(q)
        edge.msg_index.append(msg_index)

    def add_many(
        self,
        parent: str,
        child: str,
        stamp_ns: NDArray[np.int64],
        xyz: NDArray[np.float64],
        xyzw: NDArray[np.float64],
        static: bool,
        msg_index: NDArray[np.int64],
    ) -> None:
        """Transforms ``parent -> child`` of many messages at once: stamps ``(k,)``, translations ``(k, 3)``,
        quaternions ``(k, 4)``, message indices ``(k,)`` (as :meth:`add`, checked when first queried)."""
        edge = self._edge(parent, child, static)
        edge.blocks.append((np.asarray(stamp_ns, np.int64), np.asarray(xyz, np.float64).reshape(-1, 3),
                            np.asarray(xyzw, np.float64).reshape(-1, 4), np.asarray(msg_index, np.int64)))  # fmt: skip

    def _edge(self, parent: str, child: str, static: bool) -> _Edge:
        """The edge of ``child`` (frame names without a leading '/'), created on first use, to add samples to."""
        parent, child = parent.lstrip("/"), child.lstrip("/")
        edge = self.edges.get(child)
        if edge is None:
            edge = self.edges[child] = _Edge(parent, static)
        elif edge.parent != parent:
            raise TfError(f"TF frame '{child}' has two parents, '{edge.parent}' and '{parent}'")
        edge.arrays = None
        return edge

    def _usable(self, frame: str) -> _Edge:
        """The edge of ``frame`` with at least one usable sample (else a :class:`TfError` saying why)."""
        e = self.edges[frame]
        if len(e.sorted()[0]) == 0:
            raise TfError(f"TF frame '{frame}' has no usable transform: {e.reason}")
        return e

    def refused(self) -> NDArray[np.int64]:
        """Message indices all of whose transforms were refused, among the edges queried so far."""
        bad = [e.invalid for e in self.edges.values() if e.arrays is not None and e.invalid.size]
        if not bad:
            return np.zeros(0, dtype=np.int64)
        good = [e.arrays[3] for e in self.edges.values() if e.arrays is not None]
        return np.setdiff1d(np.concatenate(bad), np.concatenate(good) if good else np.zeros(0, dtype=np.int64))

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
        visited = set(seen)  # membership in O(1): a chain of 10^5 frames was quadratic with the list alone
        while frame != self.world:
            if len(seen) > MAX_CHAIN:
                raise TfError(f"TF chain from '{seen[0]}' is deeper than {MAX_CHAIN} frames: no robot or lab is")
            if frame not in self.edges:
                raise TfError(
                    f"TF frame '{seen[0]}' never connects to world frame '{self.world}' "
                    f"(its chain {' -> '.join(seen)} ends at '{frame}')"
                )
            e = self._usable(frame)
            times, et, eq, idx = e.sorted()
            if e.static:
                pt, pq, ok = et[-1:].repeat(len(at), 0), eq[-1:].repeat(len(at), 0), np.ones(len(at), bool)
                self.used.add(int(idx[-1]))
            else:
                pt, pq, ok = tf.interpolate(times, et, eq, at)
                near = np.clip(np.searchsorted(times, at), 0, len(idx) - 1)
                self.used.update(np.unique(idx[near]).tolist())
            t, q = tf.compose(pt, pq, t, q)
            valid &= ok
            frame = e.parent
            if frame in visited:
                raise TfError(f"TF tree has a cycle through '{frame}'")
            seen.append(frame)
            visited.add(frame)
        return t, q, valid

    def track(
        self, child: str
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
        """The pose of frame ``child`` in world over time: stamps (ns), positions ``(k, 3)``, quaternions
        ``(k, 4)``, the message index of each sample and ``(k,)`` True where the chain covers it.

        A static frame moves with its nearest moving ancestor: it is sampled at that one's stamps."""
        if child not in self.edges:
            raise TfError(f"TF child frame '{child}' is not in the file (frames: {', '.join(self.frames()) or 'none'})")
        edge = self._usable(child)
        stamps, et, eq, msg_idx = edge.sorted()
        if edge.static:
            self.used.update(msg_idx.tolist())
            anc, passed = edge.parent, {child}
            while anc in self.edges and self.edges[anc].static:
                if anc in passed:
                    raise TfError(f"TF tree has a cycle through '{anc}'")
                passed.add(anc)
                anc = self.edges[anc].parent
            if anc in self.edges:
                stamps, _, _, msg_idx = self.edges[anc].sorted()
                et, eq = np.repeat(et[-1:], len(stamps), 0), np.repeat(eq[-1:], len(stamps), 0)
        pt, pq, ok = self.chain(edge.parent, stamps, child)
        wt, wq = tf.compose(pt, pq, et, eq)
        self.used.update(msg_idx[ok].tolist())
        return stamps, wt, wq, msg_idx, ok
