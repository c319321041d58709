"""Synthesized MCAP output, read back with the real mcap (and rosbags) readers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from pipeline.core.ballistics import landing_error
from pipeline.core.regression import SynthesisError
from pipeline.domain.synthesis import synthesize, synthesize_many
from pipeline.schema import load_schema
from pipeline.synthesize import parse_goal, read_goals, write_mcap


def _read(path):
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append((schema.name, message.log_time, decoded))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return header, out, meta


def _t(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _headers(m) -> list:
    """The headers a message carries (its own, its transforms', its markers'); a bare time as one."""
    if hasattr(m, "header"):
        return [m.header]
    if hasattr(m, "transforms"):
        return [tr.header for tr in m.transforms]
    if hasattr(m, "markers"):
        return [mk.header for mk in m.markers]
    return [type("H", (), {"stamp": m, "frame_id": "world"})]


@pytest.fixture(scope="module")
def throws(tmp_path_factory, library_05m):
    rng = np.random.default_rng(7)
    goals = np.column_stack([rng.uniform(1.2, 5.2, 12), rng.uniform(0.1, 2.1, 12)])
    folder = tmp_path_factory.mktemp("throws")
    paths = [write_mcap(m, folder / f"t{i}.mcap", "lib") for i, m in enumerate(synthesize(library_05m, goals))]
    return goals, paths


def test_mcap_topics_types_and_stamps(throws):
    schema = load_schema("synthesized")
    spec = {t["topic"]: t["type"] for t in schema["topics"] + schema["cartesian_topics"]}
    header, msgs, meta = _read(throws[1][0])
    assert header.profile == "ros2"
    assert set(msgs) == set(spec)
    for topic, items in msgs.items():
        assert {s for s, _, _ in items} == {spec[topic]}
        for _, log_time, m in items:  # stamps = log times, frame world, wherever a message has them
            for h in _headers(m):
                assert _t(h.stamp) == log_time and h.frame_id == "world"
    assert len(msgs["/synthesized/release"]) == 1 and len(msgs["/goal"]) == 1
    hand_t = [lt for _, lt, _ in msgs["/synthesized/hand"]]
    assert hand_t == [lt for _, lt, _ in msgs["/synthesized/hand_velocity"]]
    assert np.allclose(np.diff(hand_t), 2_000_000, atol=1)  # 500 Hz
    release_t = msgs["/synthesized/release"][0][1]
    assert release_t in hand_t
    assert msgs["/goal"][0][2].point.z == pytest.approx(0.3)
    ball = msgs["/synthesized/ball"]
    assert ball[0][1] == release_t and ball[-1][2].point.z == pytest.approx(0.3)
    keys = load_schema("synthesized")["metadata"]["keys"]
    required = {k for k, v in keys.items() if "absent if" not in v}
    assert required <= set(meta["synthesis"]) <= set(keys)
    assert "over_limits" not in meta["synthesis"]  # a Cartesian library has no joints to limit
    contrib = json.loads(meta["synthesis"]["contributors"])
    assert contrib and abs(sum(c["weight"] for c in contrib)) > 0


def test_throws_from_their_own_release_land_near_the_goal(throws):
    goals, paths = throws
    errors = []
    for goal, path in zip(goals, paths, strict=True):
        _, msgs, _ = _read(path)
        rel_t, rel = msgs["/synthesized/release"][0][1], msgs["/synthesized/release"][0][2].point
        vel = {lt: m.twist.linear for _, lt, m in msgs["/synthesized/hand_velocity"]}[rel_t]
        hand = {lt: m.pose.position for _, lt, m in msgs["/synthesized/hand"]}[rel_t]
        assert [hand.x, hand.y, hand.z] == pytest.approx([rel.x, rel.y, rel.z], abs=1e-12)
        g = msgs["/goal"][0][2].point
        assert [g.x, g.y] == pytest.approx(goal.tolist())
        errors.append(landing_error([rel.x, rel.y, rel.z], [vel.x, vel.y, vel.z], [g.x, g.y], g.z)[0])
    # the README: 0.11 cm mean, 0.43 cm max over the area for the 0.5 m grid (13041 goals); within 2x here
    assert np.mean(errors) < 2 * 0.0011, errors
    assert np.max(errors) < 2 * 0.0043, errors


def test_velocity_is_the_derivative_of_the_hand_path(throws):
    _, msgs, _ = _read(throws[1][3])
    t = np.array([lt for _, lt, _ in msgs["/synthesized/hand"]]) * 1e-9
    p = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, _, m in msgs["/synthesized/hand"]])
    v = np.array(
        [[m.twist.linear.x, m.twist.linear.y, m.twist.linear.z] for _, _, m in msgs["/synthesized/hand_velocity"]]
    )
    dt = np.diff(t)[0]
    fd = (-p[4:] + 8 * p[3:-1] - 8 * p[1:-3] + p[:-4]) / (12 * dt)
    speed = np.linalg.norm(v, axis=1).max()
    assert np.max(np.abs(fd - v[2:-2])) < 2e-3 * speed


def test_rosbags_reads_the_file_too(throws):
    from rosbags.highlevel import AnyReader

    with AnyReader([throws[1][0]]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        conn = next(c for c in reader.connections if c.topic == "/synthesized/release")
        _, _, raw = next(reader.messages(connections=[conn]))
        msg = reader.deserialize(raw, conn.msgtype)
    assert counts["/goal"] == 1 and counts["/synthesized/hand"] > 100
    assert msg.header.frame_id == "world"


def test_release_states_agree_with_sampled_movement(library_05m):
    goals = np.array([[2.0, 1.0], [4.4, 0.3]])
    batch = synthesize_many(library_05m, goals)
    T, tr, (p, v) = batch.durations, batch.release_times, batch.release
    for g, m in enumerate(synthesize(library_05m, goals)):
        pm, vm = m.hand_release()
        assert m.duration == pytest.approx(T[g]) and m.release_time == pytest.approx(tr[g])
        assert np.allclose(pm, p[g], atol=1e-12) and np.allclose(vm, v[g], atol=1e-10)


def test_nearest_uses_the_examples_own_timing(library_05m, demos_05m):
    from pipeline.domain.library import BuildOptions, Library

    plain = Library.build(demos_05m, BuildOptions(aim="none"))
    m = synthesize(plain, [[3.2, 1.1]], "nearest")[0]
    own = plain.durations[list(plain.ids).index(m.contributors[0][0])]
    assert m.duration == own
    # aimed (the default), the example's timing is scaled so that its ball reaches this goal
    aimed = synthesize(library_05m, [[3.2, 1.1]], "nearest")[0]
    assert aimed.duration != own and aimed.duration == pytest.approx(own, rel=0.05)
    assert aimed.release_time / aimed.duration == pytest.approx(m.release_time / m.duration, rel=1e-12)


def test_goal_parsing(tmp_path):
    assert parse_goal("3.1,1.25", 2).tolist() == [3.1, 1.25]
    with pytest.raises(SynthesisError, match="goal '3.1' has 1 values, the library's goals have 2"):
        parse_goal("3.1", 2)
    with pytest.raises(SynthesisError, match="goal 'a,b' is not a comma-separated list of numbers"):
        parse_goal("a,b", 2)
    f = tmp_path / "goals.csv"
    f.write_text("basket_x,basket_y\n3.0,1.0\n# a comment\n4 2\n")
    got = read_goals(f, 2)
    assert got.goals.tolist() == [[3.0, 1.0], [4.0, 2.0]] and got.lines == (2, 4) and got.errors == ("", "")
    f.write_text("3.0,1.0\n3.0,x\n1 2 3\n")
    got = read_goals(f, 2)
    assert got.goals[0].tolist() == [3.0, 1.0] and np.all(np.isnan(got.goals[1:]))
    assert "goals.csv:2: not a list of numbers" in got.errors[1]
    assert "goals.csv:3: 3 finite values expected 2" in got.errors[2]


def test_implausible_durations_are_refused(library_05m):
    from pipeline.domain.synthesis import plausible_durations, timing_values

    lo, hi = library_05m.durations.min(), library_05m.durations.max()
    assert plausible_durations(library_05m, np.array([lo, hi, lo / 2.01, hi * 2.01, -1.0])).tolist() == [
        True, True, False, False, False,
    ]  # fmt: skip
    far = np.array([[20.0, -15.0]])  # the timing spline extrapolates wildly out there
    w = np.ones((1, len(library_05m.ids)))
    d, _ = timing_values(library_05m, far, "linear", w)
    assert not plausible_durations(library_05m, d)[0]
    batch = synthesize_many(library_05m, np.vstack([far, [[3.0, 1.0]]]), "constant")
    assert batch.ok.tolist() == [False, True]
    assert "outside the support" in batch.reasons[0] or "more than 2x outside the examples'" in batch.reasons[0]
