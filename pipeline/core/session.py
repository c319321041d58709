"""A simulated lab session: several designed throws in one continuous recording, as mocap would see it.

Per throw: the hand rests at the throw's start with the ball in it, throws (the designed
trajectory of :mod:`pipeline.core.throw_design`), rests at the end, then moves slowly to the next
start while the ball is fetched and the basket is moved. After release the ball flies
(with the scenario's drag, if any) until it drops into the basket (or, for a miss, onto the floor) and is not seen
again until it is back in the hand. Marker noise and occlusion gaps are added to what is
"recorded"; the truth is kept beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from pipeline.core.ballistics import DRAG_FREE, FlightModel
from pipeline.core.throw_design import DesignedThrow, ThrowScenario, design_throw


@dataclass(frozen=True)
class SessionOptions:
    """Attributes:
    rate_hz: mocap frame rate.
    rest_s: rest before each throw (s), drawn uniformly from this range.
    rest_after_s: rest after each throw (s).
    fetch_s: duration of the slow move back to the next start pose (s).
    noise_m: standard deviation of marker noise (m).
    gaps: occlusion gaps of the hand marker per throw.
    gap_ms: range of gap lengths (ms).
    latency_ms: range of the delay from a frame's stamp to its log (receive) time.
    miss_offset_m: how far the throws listed in ``misses`` are aimed from the basket (a consistent
        throw for another point, in a random direction).
    misses: indices of throws that miss.
    ball_down: what the ball does once it is down (in the basket or on the floor): ``vanish`` (no
        more samples: the marker is lost), ``lie`` (it lies where it landed) or ``bounce`` (it bounces
        off the floor, restitution 0.5, then lies), as real balls do.
    """

    rate_hz: float = 500.0
    rest_s: tuple[float, float] = (0.8, 1.4)
    rest_after_s: float = 0.6
    fetch_s: float = 2.2
    noise_m: float = 0.0015
    gaps: int = 1
    gap_ms: tuple[float, float] = (6.0, 24.0)
    latency_ms: tuple[float, float] = (1.0, 1.5)
    miss_offset_m: float = 0.4
    misses: tuple[int, ...] = ()
    ball_down: str = "vanish"


@dataclass(frozen=True)
class ThrowTruth:
    start_s: float
    end_s: float
    release_s: float
    goal: tuple[float, float]
    landing: tuple[float, float]
    hit: bool


@dataclass(frozen=True)
class Session:
    """Recorded streams (times in s from the session start) and the truth.

    Attributes:
        t: ``(n,)`` frame times.
        hand, ball: ``(n, 3)`` recorded positions in ``world`` (noise added), NaN where not seen.
        basket_t, basket: ``(k,)`` times and ``(k, 3)`` basket-opening positions (10 Hz).
        throws: truth per throw.
    """

    t: NDArray[np.float64]
    hand: NDArray[np.float64]
    ball: NDArray[np.float64]
    basket_t: NDArray[np.float64]
    basket: NDArray[np.float64]
    throws: tuple[ThrowTruth, ...]


def _min_jerk(a: NDArray[np.float64], b: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
    s = 10 * x**3 - 15 * x**4 + 6 * x**5
    return a + s[:, None] * (b - a)


def _after_throw(
    th: DesignedThrow,
    goal: NDArray[np.float64],
    height: float,
    clock: float,
    t0: float,
    dt: float,
    rest_s: float,
    down: str = "vanish",
    model: FlightModel = DRAG_FREE,
) -> tuple[NDArray[np.float64], bool, NDArray[np.float64], NDArray[np.float64]]:
    """After the throw the ball keeps flying (by ``model``) until it is in the basket or on the floor: its
    landing ``(2,)``, whether it hit, and the times and ball positions of the rest (see ``ball_down``)."""
    p0, v0 = th.release_position, th.release_velocity
    land = model.landing_point(p0, v0, height)[0]
    hit = bool(np.linalg.norm(land - goal) < 0.15)
    floor = height if hit else 0.0
    tau_a, down_a, v_hit_a = model.descent(p0, v0, floor)
    tau, down_at, v_hit = float(tau_a[0]), down_a[0], v_hit_a[0]
    ta = clock + dt * np.arange(round(rest_s / dt))
    fly_t = ta - (t0 + th.release_time)
    ball = model.positions(p0, v0, np.minimum(fly_t, tau))[0]
    after = fly_t > tau
    if down == "vanish":
        ball[after] = np.nan
    elif down == "lie" or hit:  # a ball in the basket lies in it
        ball[after] = down_at
    else:  # bounce off the floor (restitution 0.5), then lie
        v_up = np.array([0.5 * v_hit[0], 0.5 * v_hit[1], -0.5 * v_hit[2]])
        t_up = float(model.descent_time(down_at, v_up, down_at[2])[0])  # back down to the floor
        s = fly_t[after] - tau
        hop = model.positions(down_at, v_up, np.minimum(s, t_up))[0]
        ball[after] = hop
    return land, hit, np.asarray(ta, dtype=np.float64), np.asarray(ball, dtype=np.float64)


def _occlude(
    hand: NDArray[np.float64],
    t: NDArray[np.float64],
    truths: list[ThrowTruth],
    options: SessionOptions,
    rng: np.random.Generator,
) -> None:
    """Occlusion gaps of the hand marker inside each throw, away from the release (NaN in place)."""
    for tr in truths:
        for _ in range(options.gaps):
            length = rng.uniform(*options.gap_ms) / 1000
            for _attempt in range(20):
                g0 = rng.uniform(tr.start_s, tr.end_s - length)
                if g0 > tr.release_s + 0.06 or g0 + length < tr.release_s - 0.06:
                    break
            hand[(t >= g0) & (t < g0 + length)] = np.nan


def simulate_session(
    goals: NDArray[np.float64],
    scenario: ThrowScenario = ThrowScenario(),
    options: SessionOptions = SessionOptions(),
    seed: int = 0,
) -> Session:
    """Throws at ``goals (k, 2)`` in one continuous recording."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / options.rate_hz
    sc = scenario
    hand_parts: list[NDArray[np.float64]] = []
    ball_parts: list[NDArray[np.float64]] = []
    time_parts: list[NDArray[np.float64]] = []
    truths: list[ThrowTruth] = []
    basket_events: list[tuple[float, NDArray[np.float64]]] = []
    clock = 0.0
    prev_end: NDArray[np.float64] | None = None
    design = replace(sc, sample_rate_hz=options.rate_hz)
    for j, goal in enumerate(np.atleast_2d(goals)):
        aim = goal
        if j in options.misses:
            angle = rng.uniform(0, 2 * np.pi)
            aim = goal + options.miss_offset_m * np.array([np.cos(angle), np.sin(angle)])
        th = design_throw(aim, design)
        start, end = th.position[0], th.position[-1]
        basket = np.array([goal[0], goal[1], sc.basket_height])
        if prev_end is not None:  # fetch: slow move to the new start; the basket is moved meanwhile
            n = round(options.fetch_s / dt)
            x = np.arange(n) / n
            hand_parts.append(_min_jerk(prev_end, start, x))
            ball_parts.append(np.full((n, 3), np.nan))
            time_parts.append(np.asarray(clock + dt * np.arange(n), dtype=np.float64))
            basket_events.append((clock + options.fetch_s / 2, basket))
            clock += n * dt
        else:
            basket_events.append((0.0, basket))
        rest = rng.uniform(*options.rest_s)
        n_rest = round(rest / dt)
        hand_parts.append(np.repeat(start[None], n_rest, 0))
        ball_parts.append(np.repeat(start[None], n_rest, 0))
        time_parts.append(np.asarray(clock + dt * np.arange(n_rest), dtype=np.float64))
        clock += n_rest * dt
        # The throw, sampled on the session's frame grid.
        t0 = clock
        tt, pos = th.t, th.position
        release_v = th.release_velocity
        held = tt <= th.release_time
        ball = np.where(held[:, None], pos, np.nan)
        after = ~held
        fl = sc.flight.positions(th.release_position, release_v, tt[after] - th.release_time)[0]
        ball[after] = fl
        hand_parts.append(pos)
        ball_parts.append(ball)
        time_parts.append(t0 + tt)
        clock = t0 + tt[-1] + dt
        land, hit, ta, ball_after = _after_throw(
            th, goal, sc.basket_height, clock, t0, dt, options.rest_after_s, options.ball_down, sc.flight
        )
        hand_parts.append(np.repeat(pos[-1:], len(ta), 0))
        ball_parts.append(ball_after)
        time_parts.append(ta)
        clock += len(ta) * dt
        truths.append(
            ThrowTruth(
                float(t0),
                float(t0 + th.duration),
                float(t0 + th.release_time),
                (float(goal[0]), float(goal[1])),
                (float(land[0]), float(land[1])),
                hit,
            )
        )
        prev_end = end
    t = np.concatenate(time_parts)
    hand = np.concatenate(hand_parts)
    ball = np.concatenate(ball_parts)
    hand = hand + rng.normal(scale=options.noise_m, size=hand.shape)
    ball = ball + rng.normal(scale=options.noise_m, size=ball.shape)
    _occlude(hand, t, truths, options, rng)
    bt = np.arange(0.0, t[-1], 0.1)
    times = np.array([e[0] for e in basket_events])
    which = np.searchsorted(times, bt, side="right") - 1
    basket = np.array([e[1] for e in basket_events])[which] + rng.normal(scale=0.001, size=(len(bt), 3))
    return Session(t, hand, ball, bt, basket, tuple(truths))
