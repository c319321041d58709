"""Quaternion and transform helpers against scipy's Rotation (a dense, independent reference)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.core import transforms as tf

RNG = np.random.default_rng(5)
Q = Rotation.random(20, random_state=1)
V = RNG.normal(size=(20, 3))


def test_normalize_rotate_and_multiply_match_scipy():
    q = Q.as_quat()  # x, y, z, w
    assert np.allclose(tf.normalize(3.0 * q), q)
    assert np.allclose(tf.rotate(q, V), Q.apply(V))
    other = Rotation.random(20, random_state=2)
    assert np.allclose(np.abs(np.sum(tf.quat_multiply(q, other.as_quat()) * (Q * other).as_quat(), axis=1)), 1.0)


def test_compose_invert_and_yaw():
    t1, q1 = RNG.normal(size=(20, 3)), Q.as_quat()
    t2, q2 = RNG.normal(size=(20, 3)), Rotation.random(20, random_state=3).as_quat()
    t, q = tf.compose(t1, q1, t2, q2)
    assert np.allclose(t, t1 + Q.apply(t2))  # apply (t2, q2) first, then (t1, q1)
    ti, qi = tf.invert(t, q)
    t0, q0 = tf.compose(ti, qi, t, q)
    assert np.allclose(t0, 0.0, atol=1e-12) and np.allclose(np.abs(q0[:, 3]), 1.0)
    assert np.allclose(tf.rotate(tf.yaw_quaternion(np.array([np.pi / 2])), np.array([[1.0, 0, 0]])), [[0, 1.0, 0]])


def test_interpolation_between_samples_and_outside():
    times = np.array([0, 10, 20], dtype=np.int64)
    ts = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.0, 0]])
    qs = np.array(
        [[0, 0, 0, 1.0], tf.yaw_quaternion(np.array([np.pi / 2]))[0], tf.yaw_quaternion(np.array([np.pi]))[0]]
    )
    t, q, ok = tf.interpolate(times, ts, qs, np.array([5, 15, 25, -1], dtype=np.int64))
    assert ok.tolist() == [True, True, False, False]
    assert np.allclose(t[:2], [[0.5, 0, 0], [1.0, 1.0, 0]])
    yaw = Rotation.from_quat(q[:2]).as_euler("xyz")[:, 2]
    assert np.allclose(yaw, [np.pi / 4, 3 * np.pi / 4])  # slerp
