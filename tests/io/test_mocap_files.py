"""Motion-capture exports: CMU ASF/AMC pitches, BVH, C3D (written with ezc3d) and Motive/Nexus CSV."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.io.mocap import MocapError, read_mocap, to_rep103
from pipeline.io.topic_map import TopicMap, TopicMapError
from pipeline.io.tracks import TrackError, read_recording

REPO = Path(__file__).resolve().parents[2]
CMU = REPO.parent / "shared" / "data" / "external" / "mocap" / "cmu-124"
needs_cmu = pytest.mark.skipif(not (CMU / "124.asf").is_file(), reason="../shared/data/external/mocap/cmu-124 absent")


def test_up_axis_is_a_proper_rotation():
    e = np.eye(3)
    for up in ("x", "y", "z"):
        r = to_rep103(e, up)  # rows: where the file's x, y, z axes go
        assert np.isclose(np.linalg.det(r), 1.0)
        assert np.allclose(r["xyz".index(up)], [0, 0, 1])  # the file's up is z


@needs_cmu
def test_cmu_pitches_read_straight_from_asf_amc(tmp_path):
    take = read_mocap(CMU / "124_01.amc")
    bones = (CMU / "124.asf").read_text().count("begin") - 1  # the :hierarchy block has one too
    assert len(take.points) == bones + 1 and take.rate_hz == 120.0 and len(take.t_s) == 643
    assert "1/0.45 inch" in take.units and "120 Hz assumed" in take.rate_note
    # a standing person: head about 1.5 m above the feet, z up once turned into REP 103
    head, toes = to_rep103(take.points["head"], "y"), to_rep103(take.points["rtoes"], "y")
    assert 1.3 < np.median(head[:, 2] - toes[:, 2]) < 1.9
    assert len(read_mocap(CMU / "124_02.amc").t_s) == 1319


@needs_cmu
def test_cmu_pitches_segment_at_the_wrists_peak_speed(tmp_path):
    from pipeline.ingest import run as ingest_run
    from pipeline.io.tables import read_table
    from pipeline.segment import SegmentOptions
    from pipeline.segment import run as segment_run

    topic_map = TopicMap.from_dict({"up": "y", "hand": {"segment": "rwrist"}})
    ingest_run([CMU / "124_01.amc", CMU / "124_02.amc"], topic_map, tmp_path / "ing")
    acc = read_table(tmp_path / "ing", "ingested", "accounting").to_pydict()
    acc = set(zip(acc["recording_id"], acc["topic"], acc["outcome"], strict=True))
    assert ("124_01", "rwrist", "used") in acc and ("124_01", "head", "skipped") in acc
    demos, report = segment_run(tmp_path / "ing", tmp_path / "demos", SegmentOptions(basket_height=1.0))
    per = [s.split("#")[0] for s in demos.sources]
    assert sum("124_01" in s for s in per) == 1 and sum("124_02" in s for s in per) == 2
    pos = read_table(tmp_path / "ing", "ingested", "positions").to_pydict()
    for rid in ("124_01", "124_02"):
        rows = [i for i, (r, role) in enumerate(zip(pos["recording_id"], pos["role"], strict=True))
                if r == rid and role == "hand"]  # fmt: skip
        t = np.array([pos["t_s"][i] for i in rows])
        speed = np.linalg.norm(np.gradient(np.array([pos["position"][i] for i in rows]), t, axis=0), axis=1)
        for th in (th for th in report.throws if th.recording == rid):
            inside = (t >= th.start) & (t <= th.end)
            peak = t[inside][np.argmax(speed[inside])]
            assert abs(th.release - peak) < 0.05, (rid, th.release, peak)
    text = (tmp_path / "demos" / "report.md").read_text()
    assert text.count("| 124_01 |") == 1 and text.count("| 124_02 |") == 2


BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0.0 100.0 0.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT RightArm
  {
    OFFSET 20.0 50.0 0.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT RightHand
    {
      OFFSET 30.0 0.0 0.0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 10.0 0.0 0.0
      }
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.008333
0 0 0 0 0 0 0 0 0 0 0 0
5 0 0 0 0 0 90 0 0 0 0 0
0 0 0 0 0 0 0 0 0 0 0 90
"""


def test_bvh_forward_kinematics_in_metres(tmp_path):
    path = tmp_path / "arm.bvh"
    path.write_text(BVH)
    take = read_mocap(path)
    assert set(take.points) == {"Hips", "RightArm", "RightHand", "RightHand_end"}
    assert take.rate_hz == pytest.approx(120.0, rel=1e-3)
    hand = take.points["RightHand"]
    # cm offsets (20,50,0) + (30,0,0); the root's position channels (0,0,0) replace its OFFSET (0,100,0)
    assert np.allclose(hand[0], [0.5, 0.5, 0.0])
    assert np.allclose(hand[1], [0.25, 0.8, 0.0])  # root moved 5 cm, the arm turned 90 deg about z
    assert np.allclose(take.points["RightHand_end"][2], [0.5, 0.5, -0.1])  # the hand turned 90 deg about y
    cut = tmp_path / "cut.bvh"
    cut.write_text(BVH[: BVH.index("5 0 0")])
    with pytest.raises(MocapError, match=r"cut\.bvh: 1 frames of the 3 declared"):
        read_mocap(cut)
    bad = tmp_path / "bad.bvh"
    bad.write_text(BVH.replace("OFFSET 30.0", "OFFSET thirty"))
    with pytest.raises(MocapError, match=r"bad\.bvh: "):
        read_mocap(bad)


def _c3d(path: Path, n: int = 200, rate: float = 100.0, units: str | None = "mm") -> np.ndarray:
    ezc3d = pytest.importorskip("ezc3d")
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [rate]
    c["parameters"]["POINT"]["LABELS"]["value"] = ("LWRA", "RWRA", "RWRB", "BALL")
    if units:
        c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    t = np.arange(n) / rate
    xyz = np.zeros((3, 4, n))
    xyz[0] = 1000.0 * t  # 1 m/s along x, in mm
    xyz[1, 2] = 40.0  # RWRB 40 mm beside RWRA
    xyz[2] = 1200.0
    pts = np.ones((4, 4, n))
    pts[:3] = xyz
    residual = np.zeros((1, 4, n))
    residual[0, 1, 50:60] = -1.0  # RWRA occluded for 10 frames
    residual[0, 2, 100:105] = 3.0  # RWRB badly reconstructed (3 mm residual) for 5 frames
    c["data"]["points"] = pts
    c["data"]["meta_points"] = {"residuals": residual, "camera_masks": np.zeros((7, 4, n), dtype=bool)}
    c["parameters"]["ANALOG"]["RATE"]["value"] = [1000.0]
    c["parameters"]["ANALOG"]["LABELS"]["value"] = ("Fz",)
    c["data"]["analogs"] = np.zeros((1, 1, n * 10))
    c.write(str(path))
    return xyz


def test_c3d_written_with_ezc3d(tmp_path):
    path = tmp_path / "trial.c3d"
    _c3d(path)
    take = read_mocap(path)
    assert sorted(take.points) == ["BALL", "LWRA", "RWRA", "RWRB"] and take.rate_hz == 100.0
    assert take.units == "POINT:UNITS mm" and take.up == "z"
    assert np.allclose(take.points["RWRA"][10], [0.1, 0.0, 1.2])  # mm -> m
    assert np.isnan(take.points["RWRA"][50:60]).all()  # a negative residual is a gap, never a position
    topic_map = TopicMap.from_dict({"hand": {"markers": ["RWRA", "RWRB"]}, "ball": {"marker": "BALL"}})
    rec = read_recording(path, topic_map, "trial")
    hand = rec.positions["hand"]
    assert len(hand["t_s"]) == 190 and np.allclose(hand["position"][:, 1], 0.02)  # the rigid body's mean
    assert rec.gaps and rec.gaps[0][0] == "hand"
    rows = {(a[0], a[2], a[3]): a[4] for a in rec.accounting}
    assert rows[("RWRA", "skipped", "invalid sample (occluded or flagged by the system)")] == 10
    assert rows[("RWRB", "skipped", "another marker of role hand is invalid there")] == 10
    assert rows[("LWRA", "skipped", "no role maps to this marker")] == 200
    assert rows[("Fz", "skipped", "analog channels carry no positions")] == 2000
    assert rec.messages_read == 4 * 200 + 2000  # every sample is used or counted as skipped
    # residuals above the map's max_residual are gaps too: RWRB's 3 mm at frames 100-104
    assert np.isfinite(take.points["RWRB"]).all()
    strict = read_recording(path, TopicMap.from_dict({"max_residual": 2.0, "hand": {"marker": "RWRB"}}))
    assert len(strict.positions["hand"]["t_s"]) == 195


def test_c3d_defects_are_one_line_errors(tmp_path):
    path = tmp_path / "trial.c3d"
    _c3d(path)
    data = path.read_bytes()
    bad = tmp_path / "garbage.c3d"
    bad.write_bytes(b"\x00\x01not a c3d" * 40)
    with pytest.raises(MocapError, match=r"garbage\.c3d: "):
        read_mocap(bad)
    cut = tmp_path / "cut.c3d"
    cut.write_bytes(data[: len(data) // 2])  # ezc3d reads what is there; the header says how much there was
    with pytest.raises(MocapError, match=r"cut\.c3d: \d+ frames of the 200 its header declares \(the file is cut\)"):
        read_mocap(cut)


MOTIVE = (
    "Format Version,1.23,Take Name,Take 2026-12-15,Capture Frame Rate,120.000000,Export Frame Rate,120.000000,"
    "Rotation Type,Quaternion,Length Units,Millimeters,Coordinate Space,Global\n"
    """,
,Type,Marker,Marker,Marker,Marker,Marker,Marker
,Name,Thrower:RWrist,Thrower:RWrist,Thrower:RWrist,Ball,Ball,Ball
,ID,1,1,1,2,2,2
,,Position,Position,Position,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,X,Y,Z
0,0.000000,100.0,1200.0,-50.0,110.0,1250.0,-50.0
1,0.008333,110.0,1200.0,-50.0,,,
2,0.016667,120.0,1200.0,-50.0,130.0,1250.0,-50.0
"""
)

NEXUS = """Trajectories
250
,,Subject:RWRA,,,Subject:RWRB,,
Frame,Sub Frame,X,Y,Z,X,Y,Z
,,mm,mm,mm,mm,mm,mm
1,0,100,200,1300,140,200,1300
2,0,104,200,1300,,,
3,0,108,200,1300,148,200,1300

Model Outputs
"""


def test_motive_and_nexus_csv(tmp_path):
    m = tmp_path / "motive.csv"
    m.write_text(MOTIVE)
    take = read_mocap(m)
    assert sorted(take.points) == ["Ball", "Thrower:RWrist"] and take.rate_hz == 120.0 and take.up == "y"
    assert np.allclose(take.points["Thrower:RWrist"][1], [0.11, 1.2, -0.05])
    assert np.isnan(take.points["Ball"][1]).all()
    n = tmp_path / "nexus.csv"
    n.write_text(NEXUS)
    take = read_mocap(n)
    # subject prefixes kept, as the same trial's C3D has them (a map may leave them out)
    assert sorted(take.points) == ["Subject:RWRA", "Subject:RWRB"] and take.rate_hz == 250.0 and take.up == "z"
    assert np.allclose(take.t_s, [0, 0.004, 0.008]) and np.allclose(take.points["Subject:RWRA"][2], [0.108, 0.2, 1.3])
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b,c\n1,2,3\n")
    with pytest.raises(MocapError, match=r"bad\.csv: not a csv file: its content is none of C3D, BVH"):
        read_mocap(bad)
    cut = tmp_path / "cut.csv"
    cut.write_text(NEXUS.splitlines()[0] + "\n")
    with pytest.raises(MocapError, match=r"cut\.csv: "):
        read_mocap(cut)


def test_maps_for_mocap_exports(tmp_path):
    path = tmp_path / "arm.bvh"
    path.write_text(BVH)
    with pytest.raises(TrackError, match=r"arm\.bvh: a motion-capture export: map its roles to markers or segments"):
        read_recording(path, TopicMap.from_dict({"hand": {"topic": "/hand"}}))
    with pytest.raises(TrackError, match=r"arm\.bvh: role hand names segment 'RightWrist', which the file lacks"):
        read_recording(path, TopicMap.from_dict({"hand": {"segment": "RightWrist"}}))
    rec = read_recording(path, TopicMap.from_dict({"up": "y", "hand": {"segment": "RightHand"}}))
    assert np.allclose(rec.positions["hand"]["position"][0], [0.0, 0.5, 0.5])  # y up turned into z up
    with pytest.raises(TopicMapError, match="names its source twice"):
        TopicMap.from_dict({"hand": {"segment": "a", "marker": "b"}})
    with pytest.raises(TopicMapError, match='up must be "x", "y" or "z"'):
        TopicMap.from_dict({"up": "-y", "hand": {"segment": "a"}})
    with pytest.raises(TopicMapError, match="rate must be a positive number"):
        TopicMap.from_dict({"rate": 0, "hand": {"segment": "a"}})


@needs_cmu
def test_cli_inspect_proposes_a_map_that_ingests_and_segments(tmp_path):
    from click.testing import CliRunner

    from pipeline.cli import cli

    run = CliRunner().invoke
    res = run(cli, ["inspect", str(CMU / "124_01.amc"), "--write-map", str(tmp_path / "map.toml")])
    assert res.exit_code == 0, res.output
    assert "format asf/amc, 643 frames at 120 Hz" in res.output and "segment rwrist" in res.output
    text = (tmp_path / "map.toml").read_text()
    assert 'up = "y"' in text and '[hand]   # right hand\nsegment = "rhand"' in text
    res = run(cli, ["ingest", str(CMU), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "ing")])
    assert res.exit_code == 0 and "2 recording(s)" in res.output, res.output
    res = run(cli, ["segment", str(tmp_path / "ing"), "--out", str(tmp_path / "d"), "--basket-height", "1.0"])
    assert res.exit_code == 0 and "wrote 3 throws" in res.output, res.output


@needs_cmu
def test_a_cut_amc_is_refused_naming_it(tmp_path):
    from click.testing import CliRunner

    from pipeline.cli import cli

    (tmp_path / "124.asf").write_bytes((CMU / "124.asf").read_bytes())
    data = (CMU / "124_01.amc").read_bytes()
    (tmp_path / "124_01.amc").write_bytes(data[: len(data) // 2])
    (tmp_path / "map.toml").write_text('[hand]\nsegment = "rwrist"\n')
    res = CliRunner().invoke(
        cli, ["ingest", str(tmp_path / "124_01.amc"), "--map", str(tmp_path / "map.toml"), "--out", str(tmp_path / "o")]
    )
    assert res.exit_code == 1 and "124_01.amc: bone" in res.output and "the file is cut" in res.output, res.output
    assert "Traceback" not in res.output and not (tmp_path / "o").exists()
    (tmp_path / "124_01.amc").write_bytes(data)
    (tmp_path / "124.asf").write_bytes(b":bonedata\n")  # a skeleton with no bones
    res = CliRunner().invoke(cli, ["inspect", str(tmp_path / "124_01.amc")])
    assert res.exit_code == 1 and "124.asf: no :bonedata" in res.output, res.output


MOTIVE_RIGID = (
    "Format Version,1.23,Take Name,rb,Capture Frame Rate,240.000000,Export Frame Rate,240.000000,"
    "Rotation Type,Quaternion,Length Units,Meters,Coordinate Space,Global\n"
    """
,Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Marker,Marker,Marker
,Name,Hand,Hand,Hand,Hand,Hand,Hand,Hand,Hand,Ball,Ball,Ball
,ID,1,1,1,1,1,1,1,1,2,2,2
,,Rotation,Rotation,Rotation,Rotation,Position,Position,Position,Mean Marker Error,Position,Position,Position
Frame,Time (Seconds),X,Y,Z,W,X,Y,Z,,X,Y,Z
0,0.000000,0,0,0,1,0.1,1.2,0.3,0.0002,0.5,1.0,0.2
1,0.004167,0,0,0,1,0.2,1.2,0.3,0.0002,0.5,1.0,0.2
"""
)

NEXUS_DEVICES = (
    """Devices
1000
,,Force Plate::Fx
Frame,Sub Frame,Fx
,,N
1,0,0.1
1,1,0.2

"""
    + NEXUS
)


def test_real_export_layouts_rigid_bodies_devices_and_subject_prefixes(tmp_path):
    m = tmp_path / "rigid.csv"
    m.write_text(MOTIVE_RIGID)
    take = read_mocap(m)  # a rigid body's rotation columns are not its position
    assert sorted(take.points) == ["Ball", "Hand"] and take.rate_hz == 240.0
    assert np.allclose(take.points["Hand"][1], [0.2, 1.2, 0.3])
    n = tmp_path / "nexus_devices.csv"
    n.write_text(NEXUS_DEVICES)
    take = read_mocap(n)  # the Devices section before the Trajectories is counted, not read as markers
    assert sorted(take.points) == ["Subject:RWRA", "Subject:RWRB"] and take.skipped[0][0] == "Devices"
    assert take.rate_hz == 250.0
    # a map may name a marker without its subject prefix when that is unambiguous
    mm = tmp_path / "motive.csv"
    mm.write_text(MOTIVE)
    rec = read_recording(mm, TopicMap.from_dict({"up": "y", "hand": {"marker": "RWrist"}}))
    assert len(rec.positions["hand"]["t_s"]) == 3
    assert ("Thrower:RWrist", "marker", "used", "hand", 3) in rec.accounting


def _mutations(data: bytes, rng: np.random.Generator, n: int) -> list[bytes]:
    out = [data[: int(len(data) * f)] for f in (0.0, 0.01, 0.1, 0.5, 0.9, 0.999)]
    for _ in range(n):
        b = bytearray(data)
        for _ in range(int(rng.integers(1, 8))):
            k = int(rng.integers(0, len(b)))
            b[k : k + int(rng.integers(1, 16))] = bytes(rng.integers(0, 256, 1 + int(rng.integers(0, 15))))
        out.append(bytes(b))
    return out


def test_damaged_exports_give_one_line_errors_naming_the_file(tmp_path):
    """Truncations and byte damage of every export format: read, or refused with a one-line
    MocapError naming the file; never another exception."""
    rng = np.random.default_rng(7)
    _c3d(tmp_path / "ok.c3d")
    bvh, motive, nexus = tmp_path / "ok.bvh", tmp_path / "ok.csv", tmp_path / "ok_nexus.csv"
    bvh.write_text(BVH)
    motive.write_text(MOTIVE)
    nexus.write_text(NEXUS)
    sources = [tmp_path / "ok.c3d", bvh, motive, nexus]
    if (CMU / "124.asf").is_file():
        (tmp_path / "124.asf").write_bytes((CMU / "124.asf").read_bytes())
        amc = tmp_path / "124_01.amc"
        amc.write_bytes((CMU / "124_01.amc").read_bytes()[:20000])
        sources.append(amc)
    outcomes = {"read": 0, "refused": 0}
    for src in sources:
        for k, blob in enumerate(_mutations(src.read_bytes(), rng, 25)):
            bad = tmp_path / f"bad_{k}{src.suffix}"
            if src.suffix == ".amc":
                bad = tmp_path / f"124_{k:02d}.amc"  # beside its skeleton, as CMU names them
            bad.write_bytes(blob)
            try:
                read_mocap(bad)
                outcomes["read"] += 1
            except MocapError as exc:
                assert str(exc).startswith(str(bad)) and "\n" not in str(exc), str(exc)
                outcomes["refused"] += 1
    assert outcomes["refused"] > 20 and outcomes["read"] > 5, outcomes


EXPORTS = REPO.parent / "shared" / "data" / "external" / "mocap-exports"
needs_exports = pytest.mark.skipif(not EXPORTS.is_dir(), reason="../shared/data/external/mocap-exports absent")


def _bvhio_positions(path: Path, frames: list[int]) -> dict[tuple[str, int], np.ndarray]:
    """Every joint's world position at ``frames`` by bvhio (an independent reader), in the file's units."""
    bvhio = pytest.importorskip("bvhio")
    root = bvhio.readAsHierarchy(str(path))
    out = {}
    for f in frames:
        root.loadPose(f)
        for joint, _, _ in root.layout():
            out[(joint.Name, f)] = np.array(joint.PositionWorld, dtype=np.float64)
    return out


def _against_bvhio(path: Path) -> float:
    take = read_mocap(path, scale=1.0)  # the file's own units, as bvhio gives them
    n = len(take.t_s)
    ref = _bvhio_positions(path, sorted({0, n // 2, n - 1}))
    assert ref and all(name in take.points for name, _ in ref)
    return max(float(np.linalg.norm(take.points[name][f] - p)) for (name, f), p in ref.items())


@needs_exports
@pytest.mark.parametrize(
    "name", ["bandai_punch_normal_001", "20tab_test_mocapbank", "20tab_test_freebvh", "bvhio_example"]
)
def test_real_bvh_files_match_bvhio(name):
    """Position channels replace a joint's OFFSET (every Bandai joint has six channels: 1.4 m off before)."""
    assert _against_bvhio(EXPORTS / "bvh" / f"{name}.bvh") < 1e-3  # file units (cm): bvhio is float32


def test_position_channels_on_every_joint_replace_the_offsets(tmp_path):
    text = BVH.replace(
        "CHANNELS 3 Zrotation Xrotation Yrotation",
        "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    )
    frames = text.split("Frame Time: 0.008333\n")[1].strip().splitlines()
    n_joints = text.count("CHANNELS 6")
    rng = np.random.default_rng(0)
    rows = []
    for row in frames:  # the root keeps its 6 values; each other joint gets a position and its 3 angles
        v = row.split()
        rest = [f"{x:.4f}" for x in rng.uniform(-40, 40, 3 * (n_joints - 1))]
        rows.append(
            " ".join(
                v[:6] + [w for k in range(n_joints - 1) for w in rest[3 * k : 3 * k + 3] + v[6 + 3 * k : 9 + 3 * k]]
            )
        )
    path = tmp_path / "six.bvh"
    path.write_text(text.split("Frame Time: 0.008333\n")[0] + "Frame Time: 0.008333\n" + "\n".join(rows) + "\n")
    assert _against_bvhio(path) < 1e-3


def _c3d_package_points(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Labels, positions ``(frames, points, 3)`` in the file's units and residuals by the ``c3d`` package."""
    c3d = pytest.importorskip("c3d")
    import warnings

    with open(path, "rb") as f, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = c3d.Reader(f)
        labels = [s.replace("\x00", "").strip() for s in r.point_labels][: r.point_used]
        rows = np.array([p for _, p, _ in r.read_frames(copy=True)])
    return labels, rows[:, :, :3], rows[:, :, 3]


@needs_exports
@pytest.mark.parametrize("name", ["ezc3d_Vicon", "ezc3d_Qualisys", "ezc3d_Optotrak"])
def test_real_c3d_files_match_the_c3d_package(name):
    """Each file's positions (m) against the pure-Python reader: the Optotrak file, whose header declares 1149
    frames while its data holds 29 whole ones, is read with a note instead of refused as cut."""
    path = EXPORTS / "c3d" / f"{name}.c3d"
    take = read_mocap(path)
    labels, xyz, res = _c3d_package_points(path)
    assert list(take.points) == labels and len(take.t_s) == len(xyz)
    for k, label in enumerate(labels):
        ours = take.points[label]
        valid = res[:, k] >= 0
        assert np.array_equal(np.all(np.isfinite(ours), axis=1), valid)
        # the c3d package gives float32: its own rounding (0.0002 mm at 2 m) is far under the 0.01 mm asked
        assert np.max(np.abs(ours[valid] - xyz[valid, k] * 1e-3), initial=0.0) < 1e-5
    if name == "ezc3d_Optotrak":
        assert take.notes == ["the header declares 1149 frames; the data holds 29 whole frames, which are read"]


@needs_exports
def test_the_fallback_reader_gives_what_ezc3d_gives():
    from pipeline.io.mocap.c3d import _c3d_ezc3d, _c3d_package

    for path in sorted((EXPORTS / "c3d").glob("*.c3d")):
        a, b = _c3d_ezc3d(path), _c3d_package(path)
        valid = a.residual >= 0
        assert np.array_equal(valid, b.residual >= 0)
        assert np.allclose(a.xyz[:, valid], b.xyz[:, valid], rtol=2 * np.finfo(np.float32).eps, atol=0)
        assert [s.strip() for s in a.labels] == [s.replace("\x00", "").strip() for s in b.labels]
        assert a.rate == b.rate and a.analog_samples == b.analog_samples


def test_c3d_labels_beyond_used_and_duplicate_labels(tmp_path):
    ezc3d = pytest.importorskip("ezc3d")
    path = tmp_path / "relabelled.c3d"
    _c3d(path)
    c = ezc3d.c3d(str(path))
    c["parameters"]["POINT"]["LABELS"]["value"] = ("T8", "RWRA", "T8", "BALL")  # relabelled: T8 twice
    c.write(str(path))
    take = read_mocap(path)
    assert list(take.points) == ["T8", "RWRA", "T8#2", "BALL"]
    assert np.isnan(take.points["RWRA"][50:60]).all() and np.isfinite(take.points["T8"]).all()
    assert take.notes == ["duplicate labels kept as distinct markers: T8 (2 columns)"]
    # more names than POINT:USED (allowed: the first USED are the labels), written by the c3d package
    c3dpkg = pytest.importorskip("c3d")
    import warnings

    writer = c3dpkg.Writer(point_rate=100.0)
    pts = np.zeros((4, 5), dtype=np.float32)
    pts[:, :3] = 1000.0
    writer.add_frames([(pts, np.array([[]]))] * 10)
    writer.set_point_labels(["A", "B", "C", "D", "E", "F"])
    longer = tmp_path / "longer.c3d"
    with open(longer, "wb") as f, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        writer.write(f)
    take = read_mocap(longer)
    assert list(take.points) == ["A", "B", "C", "D"] and np.allclose(take.points["A"], 1.0)
    assert take.notes == ["POINT:LABELS lists 6 names for 4 points (POINT:USED): the first are labels"]


def test_motive_times_are_frame_over_the_export_rate(tmp_path):
    """Motive rounds Time (Seconds) to the millisecond; at 360 Hz that is up to 0.44 ms off, 35 % of a step."""
    head = MOTIVE.replace("120.000000", "360.000000").split("Frame,Time (Seconds),X,Y,Z,X,Y,Z\n")[0]
    rows = [f"{k},{round(k / 360, 3):.6f},{100 + k},1200,-50,110,1250,-50" for k in range(50)]
    path = tmp_path / "m360.csv"
    path.write_text(head + "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n" + "\n".join(rows) + "\n")
    take = read_mocap(path)
    assert take.rate_hz == 360.0 and np.array_equal(take.t_s, np.arange(50) / 360.0)
    assert "times are Frame / 360 Hz" in take.rate_note and "agrees to 0.44 ms" in take.rate_note
    bad = tmp_path / "bad.csv"
    bad.write_text(head + "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n" + "\n".join([*rows[:10], "10,0.5,1,2,3,4,5,6"]) + "\n")
    with pytest.raises(MocapError, match=r"bad\.csv: the Time column is 472\.2 ms away from Frame / Export Frame Rate"):
        read_mocap(bad)
    back = tmp_path / "back.csv"
    back.write_text(head + "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n" + "\n".join([rows[1], rows[0], *rows[2:]]) + "\n")
    with pytest.raises(MocapError, match=r"back\.csv: times do not increase at row 2"):
        read_mocap(back)


@needs_exports
def test_the_real_motive_export_is_timed_by_its_frames():
    take = read_mocap(EXPORTS / "csv" / "motive_test_markers_enabled.csv")
    assert take.rate_hz == 360.0 and len(take.t_s) == 1353
    assert np.allclose(np.diff(take.t_s), 1 / 360.0, rtol=0, atol=1e-12)


TRC = (
    "PathFileType\t4\t(X/Y/Z)\tthrow.trc\n"
    "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n"
    "200\t200\t3\t2\tmm\t200\t1\t3\n"
    "Frame#\tTime\tRWRA\t\t\tBALL\t\t\n"
    "\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n"
    "\n"
    "1\t0.000\t100\t1200\t50\t110\t1250\t50\n"
    "2\t0.005\t110\t1200\t50\t\t\t\n"
    "3\t0.010\t120\t1200\t50\t130\t1250\t50\n"
)


def test_trc_files_of_opensim(tmp_path):
    path = tmp_path / "throw.trc"
    path.write_text(TRC)
    take = read_mocap(path)
    assert take.format == "trc" and take.rate_hz == 200.0 and take.up == "y" and take.units == "Units mm"
    assert np.allclose(take.t_s, [0, 0.005, 0.01]) and np.allclose(take.points["RWRA"][2], [0.12, 1.2, 0.05])
    assert np.isnan(take.points["BALL"][1]).all()  # empty cells: the marker is missing
    comma = tmp_path / "comma.trc"
    comma.write_text(TRC.replace("\t", ","))
    assert np.array_equal(read_mocap(comma).points["RWRA"], take.points["RWRA"], equal_nan=True)
    cut = tmp_path / "cut.trc"
    cut.write_text(TRC[: TRC.rindex("130")])
    with pytest.raises(MocapError, match=r"cut\.trc: line 9 is cut \(6 of 8 values\)"):
        read_mocap(cut)


@needs_exports
def test_the_same_trial_as_nexus_csv_and_c3d():
    """pyomeca's Nexus CSV export and ezc3d's Vicon C3D hold the same trial: the two readers agree."""
    csv = read_mocap(EXPORTS / "csv" / "pyomeca_markers_nexus.csv")
    c3d = read_mocap(EXPORTS / "c3d" / "ezc3d_Vicon.c3d")
    common = sorted(set(csv.points) & set(c3d.points))
    assert len(common) >= 40 and csv.rate_hz == c3d.rate_hz == 100.0
    for name in common:
        a, b = csv.points[name], c3d.points[name]
        ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
        assert np.max(np.abs(a[ok] - b[ok]), initial=0.0) < 1e-5  # the CSV's rounding, under 0.01 mm
    trc = read_mocap(EXPORTS / "trc" / "pyomeca_markers.trc")
    assert trc.rate_hz == 100.0 and len(trc.points) == 51 and len(trc.t_s) == 93
    assert trc.notes == ["the header's NumFrames says 652; the file holds 93 whole rows, which are read"]


def test_formats_by_content_not_by_name(tmp_path):
    from pipeline.io.mocap import detect_mocap

    c3d = tmp_path / "trial.c3d"
    _c3d(c3d)
    named = tmp_path / "trial.bvh"  # a C3D named .bvh
    named.write_bytes(c3d.read_bytes())
    take = read_mocap(named)
    assert take.format == "c3d" and take.notes[-1] == "named .bvh but holds a c3d file: read as c3d"
    bvh = tmp_path / "arm.dat"
    bvh.write_text(BVH)
    assert detect_mocap(bvh) == "bvh" and read_mocap(bvh).format == "bvh"
    other = tmp_path / "notes.csv"
    other.write_text("a,b\n1,2\n")
    assert detect_mocap(other) is None
    with pytest.raises(MocapError, match=r"notes\.csv: not a csv file: its content is none of"):
        read_mocap(other)


def _person_bvh(unit_per_cm: float) -> str:
    """A standing figure 170 cm tall (a root, a head, two hands, two feet) in the file's units."""
    u = unit_per_cm
    return f"""HIERARCHY
ROOT Hips
{{
  OFFSET 0 {95 * u} 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Head
  {{
    OFFSET 0 {75 * u} 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {{
      OFFSET 0 {10 * u} 0
    }}
  }}
  JOINT RightHand
  {{
    OFFSET {-60 * u} {40 * u} 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {{
      OFFSET {-5 * u} 0 0
    }}
  }}
  JOINT RightFoot
  {{
    OFFSET {-10 * u} {-95 * u} 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {{
      OFFSET 0 0 {10 * u}
    }}
  }}
}}
MOTION
Frames: 3
Frame Time: 0.01
0 {95 * u} 0 0 0 0 0 0 0 0 0 0 0 0 0
0 {95 * u} 0 0 0 0 0 0 0 0 0 0 0 0 0
0 {95 * u} 0 0 0 0 0 0 0 0 0 0 0 0 0
"""


def test_units_that_look_wrong_are_warned_with_the_fix(tmp_path):
    """BVH offsets are read as cm (the exporters' usual unit): a file in mm stands 17 m tall and says so."""
    cm = tmp_path / "cm.bvh"
    cm.write_text(_person_bvh(1.0))
    assert not [n for n in read_mocap(cm).notes if n.startswith("warning")]
    mm = tmp_path / "mm.bvh"
    mm.write_text(_person_bvh(10.0))
    (warning,) = [n for n in read_mocap(mm).notes if n.startswith("warning")]
    assert "the skeleton stands 18 m tall" in warning and "scale = 0.001 in the map" in warning
    assert not [n for n in read_mocap(mm, scale=0.001).notes if n.startswith("warning")]  # the fix works


@needs_exports
def test_an_asf_whose_length_unit_means_metres_is_warned():
    """zump_skeleton.asf (endorphin) says :units length 0.01; read as CMU's inverse inches the walker's
    pelvis is 2.3 m up: the warning proposes the scale that makes it a person."""
    take = read_mocap(EXPORTS / "asf-amc" / "zump_walking.amc")
    (warning,) = [n for n in take.notes if n.startswith("warning")]
    assert "scale = 1 in the map" in warning
    assert not [n for n in read_mocap(EXPORTS / "asf-amc" / "zump_walking.amc", scale=1.0).notes if "warning" in n]


@needs_exports
def test_a_motive_export_without_markers_is_read_and_says_so():
    take = read_mocap(EXPORTS / "csv" / "motive_test_default.csv")
    assert not take.points and len(take.t_s) == 1353 and take.rate_hz == 360.0
    assert take.notes == ["the export holds frames but no marker or rigid-body columns (export them from Motive)"]


def test_a_c3d_whose_scale_is_not_a_number_is_refused(tmp_path):
    """POINT:SCALE = NaN made every sample invalid: zero samples, silently; now the file is refused."""
    path = tmp_path / "trial.c3d"
    _c3d(path)
    data = bytearray(path.read_bytes())
    at = data.find(b"SCALE")  # POINT:SCALE: name, link (2), type (4: float), no dimensions, the value
    assert data[at + 5 + 2] == 4 and data[at + 5 + 3] == 0
    data[at + 5 + 4 : at + 5 + 8] = np.array([np.nan], dtype="<f4").tobytes()
    nan = tmp_path / "nan.c3d"
    nan.write_bytes(bytes(data))
    with pytest.raises(MocapError, match=r"nan\.c3d: POINT:SCALE is nan, not a scale"):
        read_mocap(nan)


def test_c3d_labels_that_are_not_utf8_are_read_as_latin1(tmp_path):
    """ezc3d hands non-UTF-8 label bytes over as surrogate escapes, which no writer encodes: the map that
    inspect writes ended in an internal error. Such labels are read as Latin-1, and said."""
    from click.testing import CliRunner

    from pipeline.cli import cli

    path = tmp_path / "trial.c3d"
    _c3d(path)
    data = path.read_bytes()
    assert data.count(b"RWRA") == 1
    legacy = tmp_path / "legacy.c3d"
    legacy.write_bytes(data.replace(b"RWRA", b"RW\xc9A"))  # 'RWÉA' in Latin-1, not valid UTF-8
    take = read_mocap(legacy)
    assert "RWÉA" in take.points and "some labels are not UTF-8: read as Latin-1" in take.notes
    res = CliRunner().invoke(cli, ["inspect", str(legacy), "--write-map", str(tmp_path / "map.toml")])
    assert res.exit_code == 0, res.output
    assert "RWÉA" in (tmp_path / "map.toml").read_text(encoding="utf-8")
    rec = read_recording(legacy, TopicMap.from_dict({"hand": {"marker": "RWÉA"}}))
    assert len(rec.positions["hand"]["t_s"]) == 190


def test_positions_beyond_any_lab_are_invalid_samples(tmp_path):
    """A BVH whose offsets and channels are 1e308 read as 'valid' samples of 1e306 m; each such sample is
    now invalid, counted, and said in a note, and nothing overflows into a RuntimeWarning."""
    path = tmp_path / "far.bvh"
    path.write_text(
        "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
        "Yrotation\n  JOINT RightHand\n  {\n    OFFSET 1e308 1e308 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "    End Site\n    {\n      OFFSET 0 10 0\n    }\n  }\n}\nMOTION\nFrames: 3\nFrame Time: 0.01\n"
        "1e308 0 0 0 0 0 0 0 0\n0 0 0 0 0 0 0 0 0\n0 0 0 0 0 0 0 0 0\n"
    )
    take = read_mocap(path)  # RuntimeWarnings are errors in the suite
    assert np.isnan(take.points["RightHand"]).all() and np.isnan(take.points["Hips"][0]).all()
    assert np.isfinite(take.points["Hips"][1:]).all()
    assert any("beyond 1e+07 m of the origin made invalid" in n for n in take.notes), take.notes


def _skeleton_bvh(path: Path, joints: int, frames: int) -> None:
    """A BVH whose joints have no channels: a small file whose skeleton asks for joints x frames points."""
    body = "".join(f"JOINT j{k}\n{{\nOFFSET 0 1 0\nEnd Site\n{{\nOFFSET 0 1 0\n}}\n}}\n" for k in range(joints))
    path.write_text(
        "HIERARCHY\nROOT Hips\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation "
        f"Yrotation\n{body}}}\nMOTION\nFrames: {frames}\nFrame Time: 0.01\n" + "0 0 0 0 0 0\n" * frames
    )


def test_skeletons_are_bounded_by_what_they_ask_for(tmp_path):
    """A 1 MB BVH of 20,000 channel-less joints ran past 60 s and 3.5 GB; 1000 such joints x 20,000 frames
    (267 kB) took 3.2 GB. Skeletons are capped in segments and in frames x segments, with the reason."""
    from pipeline.io.mocap.take import MAX_POINT_SAMPLES, MAX_SEGMENTS

    _skeleton_bvh(tmp_path / "many.bvh", 20_000, 10)
    with pytest.raises(MocapError, match=rf"many\.bvh: the HIERARCHY has more than {MAX_SEGMENTS} joints"):
        read_mocap(tmp_path / "many.bvh")
    _skeleton_bvh(tmp_path / "long.bvh", 499, 20_000)  # 999 segments: allowed; 2e7 positions: not
    assert (tmp_path / "long.bvh").stat().st_size < 300_000 and 999 * 20_000 > MAX_POINT_SAMPLES
    with pytest.raises(MocapError, match=r"long\.bvh: 20000 frames x 999 segments is 2e\+07 positions"):
        read_mocap(tmp_path / "long.bvh")
    _skeleton_bvh(tmp_path / "fine.bvh", 40, 200)  # channel-less joints share their parent's rotation
    take = read_mocap(tmp_path / "fine.bvh")
    assert len(take.points) == 81 and np.allclose(take.points["j3_end"][0], [0.0, 0.02, 0.0])


@needs_cmu
def test_an_asf_of_too_many_bones_is_refused(tmp_path):
    from pipeline.io.mocap.take import MAX_SEGMENTS

    asf = (CMU / "124.asf").read_text()
    head, _, rest = asf.partition(":bonedata")
    bones = "".join(f"  begin\n     id {k}\n     name b{k}\n     direction 0 1 0\n     length 1\n  end\n"
                    for k in range(MAX_SEGMENTS + 1))  # fmt: skip
    (tmp_path / "124.asf").write_text(head + ":bonedata\n" + bones + ":hierarchy" + rest.partition(":hierarchy")[2])
    (tmp_path / "124_01.amc").write_bytes((CMU / "124_01.amc").read_bytes())
    with pytest.raises(MocapError, match=rf"124\.asf: :bonedata has {MAX_SEGMENTS + 1} bones, more than"):
        read_mocap(tmp_path / "124_01.amc")


def test_times_and_rates_are_checked_where_they_are_read(tmp_path):
    """Backwards, constant or NaN CSV times, a C3D POINT:RATE of 1e-30 and a BVH Frame Time of 1e308 were
    written with exit 0 (sample periods of 1e30 s); each is refused naming the file and the value."""
    head, _, rows = MOTIVE.partition("Frame,Time (Seconds),X,Y,Z,X,Y,Z\n")
    lines = rows.strip().splitlines()
    cases = {
        "same.csv": [lines[0], lines[0], lines[2]],  # a frame exported twice
        "nan.csv": [lines[0], lines[1].replace("0.008333", "nan"), lines[2]],
    }
    for name, body in cases.items():
        (tmp_path / name).write_text(head + "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n" + "\n".join(body) + "\n")
    with pytest.raises(MocapError, match=r"same\.csv: times do not increase at row \d"):
        read_mocap(tmp_path / "same.csv")
    take = read_mocap(tmp_path / "nan.csv")  # the frames time it; the Time column's blank is said
    assert np.array_equal(take.t_s, np.arange(3) / 120.0) and "1 of its values are not numbers" in take.rate_note
    (tmp_path / "nanframe.csv").write_text(
        head + "Frame,Time (Seconds),X,Y,Z,X,Y,Z\n" + "\n".join([lines[0], "nan" + lines[1][1:], lines[2]]) + "\n"
    )
    take = read_mocap(tmp_path / "nanframe.csv")
    assert take.rate_note.startswith("the Frame column holds values that are not numbers: from the Time column")
    (tmp_path / "slow.bvh").write_text(BVH.replace("Frame Time: 0.008333", "Frame Time: 1e308"))
    with pytest.raises(MocapError, match=r"slow\.bvh: a frame rate of 1e-308 Hz is no motion-capture rate"):
        read_mocap(tmp_path / "slow.bvh")
    _c3d(tmp_path / "ok.c3d")
    data = bytearray((tmp_path / "ok.c3d").read_bytes())
    at = [k for k in range(len(data) - 12) if data[k : k + 4] == b"RATE"
          and np.frombuffer(bytes(data[k + 8 : k + 12]), "<f4")[0] == 100.0]  # fmt: skip
    assert at  # POINT:RATE (and ezc3d's copy of it): name, link (2), type, no dimensions, the value
    for k in at:
        data[k + 8 : k + 12] = np.array([1e-30], dtype="<f4").tobytes()
    (tmp_path / "slow.c3d").write_bytes(bytes(data))
    with pytest.raises(MocapError, match=r"slow\.c3d: a frame rate of 1e-30 Hz is no motion-capture rate"):
        read_mocap(tmp_path / "slow.c3d")
