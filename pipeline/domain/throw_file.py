"""A synthesized movement as the arrays its MCAP file holds (:class:`~pipeline.io.synthesized_mcap.ThrowFile`):
the hand (forward kinematics of the joints in joint space), the release, the predicted flight, the arm's
links and the ``synthesis`` metadata. Used by ``synthesize`` (one file per goal) and by ``report``
(``evaluation.mcap``, fold after fold)."""

from __future__ import annotations

import json

import numpy as np
from numpy.typing import NDArray

from pipeline.core.kinematics import Arm
from pipeline.domain.library import Library
from pipeline.domain.synthesis import SynthesisError, SynthesizedMovement, landing_uncertainty
from pipeline.io.synthesized_mcap import ArmTrack, ThrowFile

__all__ = ["arm_track", "goal_height", "throw_file"]


def goal_height(library: Library) -> float:
    m = library.manifest
    if not m.space.is_joint and len(m.position_names) != 3:
        raise SynthesisError(
            f"{m.source_name}: MCAP output needs a Cartesian (x, y, z) or a joint-space library, this one has "
            f"{len(m.position_names)} dimensions"
        )
    return float(m.goal_height) if m.goal_height is not None else 0.0


def throw_file(movement: SynthesizedMovement, library_name: str, start_ns: int = 0, radius: bool = True) -> ThrowFile:
    """What the MCAP file of ``movement`` holds (:func:`write_mcap`), as arrays; ``radius`` False leaves
    the landing radius out (a leave-one-out fold's library would learn its own, for nothing)."""
    lib = movement.library
    height = goal_height(lib)
    rate = lib.manifest.sample_rate_hz
    t = movement.sample_times(rate)
    ns = start_ns + np.round(t * 1e9).astype(np.int64)
    q, qd = movement.state(t)
    pos, vel = lib.manifest.space.hand(q, qd)
    goal3 = np.array([*movement.goal_xy(), height])
    meta: dict[str, str] = {
        "goal": json.dumps(movement.goal.tolist()),
        "goal_names": json.dumps(list(lib.manifest.goal_names)),
        "method": movement.method,
        "library": library_name,
        "duration_s": repr(movement.duration),
        "release_time_s": repr(movement.release_time),
        "start_time_ns": str(start_ns),
        "extrapolated": str(movement.extrapolated).lower(),
        "timing_aim": lib.manifest.timing.aim,
        **({"over_limits": movement.over_limits or "none"} if lib.manifest.space.is_joint else {}),
        "contributors": json.dumps([{"example_id": i, "weight": w} for i, w in movement.contributors]),
    }
    arm = arm_track(lib.manifest.space.arm(), q, qd, movement.acceleration(t)) if lib.manifest.space.is_joint else None
    if movement.release_time is None:
        return ThrowFile(ns, goal3, pos, vel, meta, arm=arm)
    p_r, v_r = movement.hand_release()
    t_r_ns = start_ns + int(np.round(movement.release_time * 1e9))
    landing = lib.landing(p_r[None], v_r[None])[0]
    sampled = lib.flight.sampled(p_r, v_r, height, rate)
    flight_ns, flight = None, None
    if sampled is not None:
        ft, flight = sampled
        flight_ns = t_r_ns + np.round(ft * 1e9).astype(np.int64)
    meta["release_position"] = json.dumps(p_r.tolist())
    meta["release_velocity"] = json.dumps(v_r.tolist())
    meta["predicted_landing"] = json.dumps(landing.tolist())
    meta["predicted_error_m"] = repr(float(np.linalg.norm(landing - goal3[:2])))
    u = landing_uncertainty(lib) if radius else None
    if u is not None:
        meta["landing_radius_90_m"] = repr(float(u.radius(lib.goals, movement.goal[None])[0]))
    meta["flight_model"] = json.dumps(lib.manifest.flight.to_dict())
    return ThrowFile(ns, goal3, pos, vel, meta, t_r_ns, p_r, flight_ns, flight, arm)


def arm_track(arm: Arm, q: NDArray[np.float64], qd: NDArray[np.float64], qdd: NDArray[np.float64]) -> ArmTrack:
    """The arm's URDF, joints and links (forward kinematics per sample) for :class:`ArmTrack`."""
    root = arm.model.frames[1].name if len(arm.model.frames) > 1 else "base_link"
    poses = [arm.link_poses(qk) for qk in q]
    links = tuple((parent, child) for parent, child, _, _ in poses[0]) if poses else ()
    n, n_links = len(q), len(links)
    link_t = np.array([[tr for _, _, tr, _ in pk] for pk in poses], dtype=np.float64).reshape(n, n_links, 3)
    link_q = np.array([[qu for _, _, _, qu in pk] for pk in poses], dtype=np.float64).reshape(n, n_links, 4)
    fixed = arm.fixed_links()
    return ArmTrack(
        arm.urdf, tuple(arm.joint_names), root, np.asarray(arm.base, dtype=np.float64), quat_of(arm._rot()),
        links, link_t, link_q, q, qd, qdd, tuple(child in fixed for _, child in links),
    )  # fmt: skip


def quat_of(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    import pinocchio as pin

    quat = pin.Quaternion(rot)
    return np.array([quat.x, quat.y, quat.z, quat.w])
