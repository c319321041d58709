"""The TF buffer on its own: chains, static ancestors, interpolation, cycles, frames that never reach world."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core import transforms as tf
from pipeline.core.tf_buffer import TfBuffer, TfError

Q90 = tuple(tf.yaw_quaternion(np.pi / 2).tolist())


def _buffer() -> TfBuffer:
    b = TfBuffer("world")
    b.add("/world", "mocap", 0, (1.0, 0.0, 0.0), Q90, True, 0)  # static: mocap turned 90 deg about z
    for k in range(5):  # the hand moves along mocap x at 1 m/s, stamps 0.0 .. 0.4 s
        b.add("mocap", "hand", k * 100_000_000, (0.1 * k, 0.0, 0.0), None, False, 1 + k)
    b.add("hand", "marker", 0, (0.0, 0.0, 0.5), None, True, 6)  # static child of a moving frame
    return b


def test_chain_composes_static_and_interpolated_edges():
    b = _buffer()
    t, q, ok = b.chain("hand", np.array([50_000_000, 250_000_000, 900_000_000]))
    assert ok.tolist() == [True, True, False]  # 0.9 s is past the last hand sample
    assert np.allclose(t[:2], [[1.0, 0.05, 0.0], [1.0, 0.25, 0.0]])  # mocap x is world y
    assert np.allclose(tf.rotate(q[:1], np.array([[1.0, 0.0, 0.0]])), [[0.0, 1.0, 0.0]])
    assert 0 in b.used and b.used <= set(range(6))  # the static edge and the samples interpolated between


def test_static_frame_moves_with_its_moving_ancestor():
    stamps, pos, _, idx, ok = _buffer().track("marker")
    assert len(stamps) == 5 and ok.all() and idx.tolist() == [1, 2, 3, 4, 5]
    assert np.allclose(pos[:, 2], 0.5) and np.allclose(pos[:, 1], 0.1 * np.arange(5))


def test_errors_name_the_frames():
    b = _buffer()
    b.add("nowhere", "lost", 0, (0.0, 0.0, 0.0), None, True, 7)
    with pytest.raises(TfError, match="TF frame 'lost' never connects to world frame 'world' .*ends at 'nowhere'"):
        b.track("lost")
    with pytest.raises(TfError, match="two parents, 'mocap' and 'world'"):
        b.add("world", "hand", 0, (0.0, 0.0, 0.0), None, False, 8)
    c = TfBuffer("world")
    c.add("a", "b", 0, (0.0, 0.0, 0.0), None, True, 0)
    c.add("b", "a", 0, (0.0, 0.0, 0.0), None, True, 1)
    with pytest.raises(TfError, match="cycle through"):
        c.chain("a", np.array([0]))
    with pytest.raises(TfError, match="TF child frame 'x' is not in the file"):
        c.track("x")


def test_deep_chains_are_bounded_and_cycles_refused(monkeypatch):
    """A chain deeper than MAX_CHAIN frames (10^5 frames took minutes: membership was checked in a list) or
    a cycle of static frames is refused; within the bound the chain composes."""
    from pipeline.core import tf_buffer

    monkeypatch.setattr(tf_buffer, "MAX_CHAIN", 100)

    def chain(depth: int) -> TfBuffer:
        b = TfBuffer("world")
        names = ["world"] + [f"f{i}" for i in range(depth)]
        for i in range(depth):
            b.add(names[i], names[i + 1], 0, (0.0, 0.0, 0.001), (0.0, 0.0, 0.0, 1.0), True, i)
        return b

    t, _, ok = chain(99).chain("f98", np.array([0]))
    assert ok.all() and abs(t[0, 2] - 0.099) < 1e-12
    with pytest.raises(TfError, match="deeper than 100 frames"):
        chain(105).chain("f104", np.array([0]))
    loop = TfBuffer("world")
    loop.add("a", "b", 0, (0.0, 0.0, 0.0), None, True, 0)
    loop.add("b", "a", 0, (0.0, 0.0, 0.0), None, True, 1)
    with pytest.raises(TfError, match="cycle"):
        loop.track("a")


def test_damaged_values_are_refused_with_the_reason_and_no_overflow():
    """A corrupt translation of 1e306 m was a 'valid' sample, and a quaternion of 1e200 overflowed in
    ``norm`` (a RuntimeWarning among the CLI's lines); both are refused samples with their reason."""
    assert tf.valid_position(np.array([[6.4e6, 0.0, 0.0], [1e306, 0.0, 0.0], [np.nan, 0, 0]])).tolist() == [
        True,
        False,
        False,
    ]
    b = _buffer()
    b.add("mocap", "hand", 450_000_000, (1e306, 0.0, 0.0), None, False, 7)
    b.add("mocap", "ball", 0, (0.0, 0.0, 0.0), (1e200, 0.0, 0.0, 1.0), False, 8)
    b.add("mocap", "ball", 10_000_000, (0.0, 0.0, 0.0), None, False, 9)
    stamps, _, _, idx, ok = b.track("hand")  # RuntimeWarnings are errors in the suite
    assert 7 not in idx.tolist() and 7 in b.refused().tolist()
    b.track("ball")
    assert 8 in b.refused().tolist()
    assert "not finite or beyond 1e+07 m" in b.edges["hand"].reason
    assert "norm inf, not 1" in b.edges["ball"].reason
