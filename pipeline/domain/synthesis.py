"""Synthesis: a movement for a new goal from a library (paper §III-B, §III-C).

Regression gives the spline coefficients on normalized time, the timing function the duration T
and release time t_r; the knots are scaled by T (eq. 12), and the movement is turned from the
library frame back into ``world``. :func:`synthesize_many` does this for any number of goals at
once and refuses goal by goal (outside every example's support, a local linear model the supporting
examples do not determine, or a predicted duration far outside the examples'), never the batch.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.bspline import evaluate, evaluate_orders, retime
from pipeline.core.kinematics import LimitUse, limit_use
from pipeline.core.limits import peak_rates
from pipeline.core.regression import METHODS, Refusal, SynthesisError
from pipeline.core.uncertainty import LandingUncertainty, fit_landing_uncertainty
from pipeline.domain.library import Library, hand_release_states
from pipeline.domain.summary import html_summary, line_summary
from pipeline.progress import Progress, as_progress

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

__all__ = [
    "DURATION_FACTOR",
    "Batch",
    "Refusal",
    "SynthesisError",
    "SynthesizedMovement",
    "landing_uncertainty",
    "plausible_durations",
    "synthesize",
    "synthesize_many",
    "with_uncertainty",
]

MAX_RATE_HZ = 1e5
"""Most samples per second a movement is sampled at (a controller's rate is 1 kHz)."""
DURATION_FACTOR = 2.0
"""A synthesized duration must lie within this factor of the examples' shortest and longest."""


@dataclass(frozen=True, eq=False)
class SynthesizedMovement:
    """A movement for one goal.

    Attributes
    ----------
    goal : ndarray, shape (m,)
        The query goal, in the library's goal units (m).
    method : str
        Regression method.
    knots : ndarray
        Normalized knot vector K_L (the re-timed one is ``knots * duration``).
    coefficients : ndarray, shape (N, D)
        Spline coefficients in the library frame.
    duration : float
        T, s.
    release_time : float or None
        t_r, s.
    yaw : float
        Heading of the library frame, rad (0 for ``world``).
    contributors : tuple of (str, float)
        ``(example_id, weight)`` with non-zero weight, largest first.
    extrapolated : bool
        The goal lies outside the bounding box of the examples' goals.
    library : Library
    """

    goal: NDArray[np.float64]
    method: str
    knots: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    duration: float
    release_time: float | None
    yaw: float
    contributors: tuple[tuple[str, float], ...]
    extrapolated: bool
    library: Library
    over_limits: str = ""
    """Joint-space libraries: the limits this movement exceeds (``""``: none), kept with ``allow_over_limits``."""

    def state(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Position ``(n, D)`` and velocity ``(n, D)`` (per second) in ``world`` at times ``t`` in [0, T] s."""
        tt = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        k = retime(self.knots, self.duration)
        p, v = evaluate_orders(self.coefficients, k, tt, (0, 1))
        wp, wv = self.library.frame.to_world(p, v, self.yaw)
        assert wv is not None
        return wp, wv

    def acceleration(self, t: ArrayLike) -> NDArray[np.float64]:
        """Second derivative ``(n, D)`` (per second squared) in ``world`` at times ``t`` in [0, T] s."""
        tt = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        k = retime(self.knots, self.duration)
        a = evaluate(self.coefficients, k, tt, nu=2)
        _, wa = self.library.frame.to_world(np.zeros_like(a), a, self.yaw)  # turned like a velocity
        assert wa is not None
        return wa

    def hand_state(self, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Hand position and velocity ``(n, 3)`` in world (m, m/s) at times ``t`` s (FK in joint space)."""
        p, v = self.state(t)
        return self.library.manifest.space.hand(p, v)

    def sample_times(self, rate_hz: float) -> NDArray[np.float64]:
        """Sample times over [0, T] at ``rate_hz``, on a grid that contains the release time exactly."""
        if not (np.isfinite(rate_hz) and 0 < rate_hz <= MAX_RATE_HZ):
            raise SynthesisError(f"sample rate must be a number in (0, {MAX_RATE_HZ:g}] Hz, got {rate_hz}")
        dt = 1.0 / rate_hz
        anchor = self.release_time if self.release_time is not None else 0.0
        k0 = -int(np.floor(anchor / dt + 1e-9))
        k1 = int(np.floor((self.duration - anchor) / dt + 1e-9))
        return np.asarray(anchor + dt * np.arange(k0, k1 + 1), dtype=np.float64)

    def release_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Trajectory position and velocity ``(D,)`` at the release (joints for joint space)."""
        if self.release_time is None:
            raise SynthesisError("this library's movements have no release time")
        p, v = self.state([self.release_time])
        return p[0], v[0]

    def hand_release(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Hand position and velocity ``(3,)`` in world at the release."""
        if self.release_time is None:
            raise SynthesisError("this library's movements have no release time")
        p, v = self.hand_state([self.release_time])
        return p[0], v[0]

    def predicted_landing(self) -> NDArray[np.float64] | None:
        """Where the ball released by this movement descends through the basket height ``(2,)``, m."""
        height = self.library.manifest.goal_height
        if self.release_time is None or height is None:
            return None
        p, v = self.hand_release()
        return np.asarray(self.library.landing(p[None], v[None])[0], dtype=np.float64)

    def goal_xy(self) -> NDArray[np.float64]:
        gx, gy = self.library.frame.goal_xy
        return np.array([self.goal[gx], self.goal[gy]])

    def limit_use(self, rate_hz: float = 500.0) -> LimitUse:
        """Joint-space movement: peak joint speeds and accelerations of the re-timed joints against the limits."""
        space = self.library.manifest.space
        arm = space.arm()
        t = self.sample_times(rate_hz)
        _, qd = self.state(t)
        assert space.robot is not None
        return limit_use(t, qd, arm.joint_names, space.robot.speed_limits(), space.robot.acceleration_array())

    def __repr__(self) -> str:
        goal = ", ".join(f"{v:.4g}" for v in self.goal)
        return line_summary("SynthesizedMovement", f"for goal ({goal})", {"": self.describe()}).replace(":  ", ": ")

    def _repr_html_(self) -> str:
        goal = ", ".join(f"{v:.4g}" for v in self.goal)
        return html_summary("SynthesizedMovement", f"for goal ({goal})", {"movement": self.describe(),
                            "contributors": ", ".join(f"{i} ({w:.2f})" for i, w in self.contributors[:8])})  # fmt: skip

    def to_pandas(self, rate_hz: float = 500.0) -> pd.DataFrame:
        """The movement sampled at ``rate_hz``: time (s) and each position and velocity (the library's
        units: m and m/s, or rad and rad/s)."""
        import pandas as pd

        t = self.sample_times(rate_hz)
        p, v = self.state(t)
        names = self.library.manifest.position_names
        cols: dict[str, object] = {"t_s": t}
        cols |= {n: p[:, k] for k, n in enumerate(names)}
        cols |= {f"d{n}": v[:, k] for k, n in enumerate(names)}
        return pd.DataFrame(cols)

    def describe(self) -> str:
        """One line for people: timing and, for a throw, where the ball is predicted to land."""
        text = f"{self.method}, T = {self.duration:.3f} s"
        if self.release_time is None:
            return text
        text += f", release at {self.release_time:.3f} s"
        landing = self.predicted_landing()
        if landing is not None:
            _, v = self.hand_release()
            err = float(np.linalg.norm(landing - self.goal_xy()))
            text += f" at {np.linalg.norm(v):.2f} m/s, predicted landing {err * 1000:.1f} mm from the goal"
        if self.library.manifest.space.is_joint:
            lim = self.limit_use()
            text += f", joint speed up to {lim.worst_speed_ratio:.2f}x its limit"
            if lim.exceeded:
                more = ", ...)" if len(lim.exceeded) > 1 else ")"
                text += f" ({len(lim.exceeded)} joint limit(s) exceeded: {lim.exceeded[0]}" + more
        return text + (" (extrapolated)" if self.extrapolated else "")


def _method(library: Library, method: str | None) -> str:
    m = method or library.manifest.default_method
    if m not in METHODS:
        raise SynthesisError(f"unknown method '{m}'; choose one of {', '.join(METHODS)}")
    return m


def _queries(library: Library, goals: ArrayLike) -> NDArray[np.float64]:
    try:
        q = np.asarray(goals, dtype=np.float64)
    except (TypeError, ValueError):
        raise SynthesisError(f"goals must be numbers (g, {library.goals.shape[1]}), got {str(goals)[:60]!r}") from None
    q = q.reshape(1, -1) if q.ndim == 1 else q
    if q.ndim != 2 or q.shape[1] != library.goals.shape[1]:
        raise SynthesisError(
            f"goals have shape {q.shape}, the library's goals have {library.goals.shape[1]} dimensions"
        )
    return q


def synthesize(
    library: Library,
    goals: ArrayLike,
    method: str | None = None,
    max_miss: float | None = None,
    allow_over_limits: bool = False,
) -> list[SynthesizedMovement]:
    """One movement per goal ``(g, m)``; raises :class:`SynthesisError` if any goal is refused
    (use :func:`synthesize_many` for a status per goal)."""
    batch = synthesize_many(library, goals, method, max_miss, allow_over_limits)
    bad = np.nonzero(~batch.ok)[0]
    if bad.size:
        raise SynthesisError(batch.reasons[int(bad[0])], batch.refusals[int(bad[0])])
    return [batch.movement(i) for i in range(len(batch.goals))]


@dataclass(frozen=True, eq=False)
class Batch:
    """Movements for ``g`` goals with a status per goal.

    Attributes
    ----------
    library : Library
    method : str
    goals : ndarray, shape (g, m)
    ok : ndarray of bool, shape (g,)
        False where the goal was refused; ``refusals[i]`` says which kind, ``reasons[i]`` in words.
    reasons : tuple of str
        ``""`` for synthesized goals.
    refusals : tuple of Refusal or None
        The code of each refusal (None for synthesized goals): at most a handful of kinds, to group by.
    coefficients : ndarray, shape (g, N, D)
        In the library frame (NaN where refused).
    weights : ndarray, shape (g, n)
        Kernel weight of every example.
    durations, release_times : ndarray, shape (g,)
        T and t_r, s (NaN where refused or without release).
    release_position, release_velocity : ndarray, shape (g, 3)
        The hand at the release in world, m and m/s (NaN where refused or without release).
    landing : ndarray, shape (g, 2)
        Where the released ball descends through the basket height, m (NaN where there is none).
    over_limits : tuple of str
        Joint-space libraries: the limits each goal's movement exceeds (kept with ``allow_over_limits``).
    """

    library: Library
    method: str
    goals: NDArray[np.float64]
    ok: NDArray[np.bool_]
    reasons: tuple[str, ...]
    coefficients: NDArray[np.float64]
    weights: NDArray[np.float64]
    durations: NDArray[np.float64]
    release_times: NDArray[np.float64]
    release_position: NDArray[np.float64]
    release_velocity: NDArray[np.float64]
    landing: NDArray[np.float64]
    over_limits: tuple[str, ...] = ()
    """Joint-space libraries: per goal, the limits its movement exceeds (``""``: none)."""
    refusals: tuple[Refusal | None, ...] = ()

    def __len__(self) -> int:
        return len(self.goals)

    def __repr__(self) -> str:
        counts = self.refusal_counts()
        refused = ", ".join(f"{n} {c}" for c, n in counts.items())
        return (
            f"<Batch of {len(self)} goals, method {self.method}: {int(self.ok.sum())} ok"
            + (f", {len(self) - int(self.ok.sum())} refused ({refused})" if counts else "")
            + ">"
        )

    def _repr_html_(self) -> str:
        rows = "".join(f"<tr><td>{c}</td><td>{n}</td></tr>" for c, n in self.refusal_counts().items())
        return f"<b>Batch</b> of {len(self)} goals (method {self.method}): {int(self.ok.sum())} ok" + (
            f"<table><tr><th>refusal</th><th>goals</th></tr>{rows}</table>" if rows else ""
        )

    def refusal_counts(self) -> dict[str, int]:
        """How many goals each kind of refusal took, most first."""
        from collections import Counter

        return dict(Counter(str(c) for c in self.refusals if c is not None).most_common())

    def movement(self, i: int) -> SynthesizedMovement:
        """The movement for goal ``i`` (a :class:`SynthesisError` if it was refused)."""
        if not -len(self) <= i < len(self):
            raise SynthesisError(f"goal {i} is not in this batch of {len(self)} goal(s)")
        if not self.ok[i]:
            raise SynthesisError(self.reasons[i], self.refusals[i] if self.refusals else None)
        lib, w = self.library, self.weights[i]
        order = np.argsort(-w, kind="stable")
        lo, hi = lib.goals.min(axis=0), lib.goals.max(axis=0)
        q = self.goals[i]
        rel = self.release_times[i]
        return SynthesizedMovement(
            goal=q,
            method=self.method,
            knots=lib.knots,
            coefficients=self.coefficients[i],
            duration=float(self.durations[i]),
            release_time=None if not np.isfinite(rel) else float(rel),
            yaw=float(lib.frame.yaw(q[None])[0]),
            contributors=tuple((lib.ids[k], float(w[k])) for k in order if w[k] > 0),
            extrapolated=bool(np.any(q < lo - 1e-9) or np.any(q > hi + 1e-9)),
            library=lib,
            over_limits=self.over_limits[i] if self.over_limits else "",
        )

    @property
    def release(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Hand position and velocity ``(g, 3)`` in world at the release, m and m/s (NaN where refused)."""
        return self.release_position, self.release_velocity

    @property
    def landing_error(self) -> NDArray[np.float64]:
        """Distance ``(g,)`` of the predicted landing from the goal, m (NaN if none)."""
        gx, gy = self.library.frame.goal_xy
        return np.asarray(np.linalg.norm(self.landing - self.goals[:, [gx, gy]], axis=1), dtype=np.float64)

    @property
    def landing_radius(self) -> NDArray[np.float64]:
        """``(g,)`` the radius the landing falls within with 90 % probability (the library's radius model,
        from leave-one-out, :mod:`pipeline.core.uncertainty`), m; NaN where refused or for no throw."""
        u = landing_uncertainty(self.library)
        out = np.full(len(self), np.nan)
        if u is not None and self.ok.any():
            out[self.ok] = u.radius(self.library.goals, self.goals[self.ok])
        return out

    def arrow(
        self,
        files: list[str | None] | None = None,
        lines: list[int] | None = None,
        invalid: list[str] | None = None,
        library_path: str | None = None,
    ) -> pa.Table:
        """The flat table of ``schemas/synthesis_index.json``, one row per goal: ``files`` and ``lines``
        (a goals file's MCAP files and line numbers) and ``invalid`` (a message where a line held no goal)
        fill the columns the API leaves null."""
        from pipeline.io.tables import make_table, nan_as_null

        g, names = len(self), list(self.library.manifest.goal_names)
        status = np.where(self.ok, "ok", "refused").astype(object)
        codes: list[str | None] = [None if c is None else str(c) for c in (self.refusals or (None,) * g)]
        reasons = list(self.reasons)
        for k, err in enumerate(invalid or ()):
            if err:
                status[k], codes[k], reasons[k] = "invalid", str(Refusal.INVALID_GOAL), err
        p, v = self.release
        cols: dict[str, object] = {"file": files or [None] * g, "line": lines or [None] * g}
        goals = self.goals.copy()
        if invalid:
            goals[[bool(e) for e in invalid]] = np.nan
        for k, name in enumerate(names):
            cols[f"goal_{name}"] = nan_as_null(goals[:, k])
        cols |= {"status": status.tolist(), "refusal": codes, "reason": reasons}
        cols |= {"duration_s": nan_as_null(self.durations), "release_time_s": nan_as_null(self.release_times)}
        for k, axis in enumerate("xyz"):
            cols[f"release_{axis}_m"] = nan_as_null(p[:, k])
        for k, axis in enumerate("xyz"):
            cols[f"release_v{axis}_m_s"] = nan_as_null(v[:, k])
        cols["release_speed_m_s"] = nan_as_null(np.linalg.norm(v, axis=1))
        cols["landing_x_m"], cols["landing_y_m"] = nan_as_null(self.landing[:, 0]), nan_as_null(self.landing[:, 1])
        cols["landing_error_m"] = nan_as_null(self.landing_error)
        cols["landing_radius_90_m"] = nan_as_null(self.landing_radius)
        meta: dict[str, object] = {"method": self.method, "goal_names": names,
                                   "goal_units": list(self.library.manifest.goal_units)}  # fmt: skip
        if library_path is not None:
            meta["library"] = library_path
        return make_table("synthesis_index", "index", cols, meta)

    def table(self) -> pd.DataFrame:
        """One row per goal (``schemas/synthesis_index.json``): goal, status, refusal code and reason,
        duration and release time (s), release position, velocity and speed (world, m and m/s), predicted
        landing (m) and its distance from the goal (m); NaN where refused."""
        return self.arrow().to_pandas()

    to_pandas = table


_LEARNED: weakref.WeakKeyDictionary[Library, LandingUncertainty | None] = weakref.WeakKeyDictionary()


def landing_uncertainty(library: Library) -> LandingUncertainty | None:
    """The library's landing radius model (:mod:`pipeline.core.uncertainty`): its manifest's, else learned
    once per library object from a leave-one-out on its own knots (each example synthesized from the
    others with local timing; about 6 ms a fold). None for a movement that is no throw, or fewer than 6 examples."""
    if library.manifest.uncertainty is not None:
        return library.manifest.uncertainty
    if library not in _LEARNED:
        _LEARNED[library] = None
        if library.is_throw and len(library.ids) >= 6:
            errors = np.full(len(library.ids), np.nan)
            # a design without one example is no longer the regular design the spline timing needs: a fold
            # times locally, as `build` would choose for it (the report's refit folds do)
            for i, fold in library.local_folds():
                batch = synthesize_many(fold, library.goals[i], max_miss=np.inf, allow_over_limits=True,
                                        check_limits=False)  # fmt: skip
                errors[i] = batch.landing_error[0]
            _LEARNED[library] = fit_landing_uncertainty(library.goals, errors)
    return _LEARNED[library]


def with_uncertainty(library: Library) -> Library:
    """``library`` with :func:`landing_uncertainty` in its manifest, so that :meth:`Library.save` stores it
    (``pipeline build`` does this)."""
    u = landing_uncertainty(library)
    if library.manifest.uncertainty is not None or u is None:
        return library
    return replace(library, manifest=replace(library.manifest, uncertainty=u))


PROGRESS_CHUNK = 4096
"""Goals per step of a progress bar of :func:`synthesize_many`."""


def _concat(parts: list[Batch]) -> Batch:
    """One batch of the goals of ``parts``, in order."""

    def cat(name: str) -> NDArray[Any]:
        return np.concatenate([getattr(b, name) for b in parts])

    def join(name: str) -> tuple[Any, ...]:
        return tuple(x for b in parts for x in getattr(b, name))

    b = parts[0]
    return Batch(b.library, b.method, cat("goals"), cat("ok"), join("reasons"), cat("coefficients"), cat("weights"),
                 cat("durations"), cat("release_times"), cat("release_position"), cat("release_velocity"),
                 cat("landing"), join("over_limits"), join("refusals"))  # fmt: skip


@dataclass
class _Refusals:
    """The goals refused so far while a batch is synthesized: a code and a message per goal."""

    codes: list[Refusal | None]
    messages: list[str]

    def open(self) -> NDArray[np.bool_]:
        """``(g,)`` True for the goals not refused so far."""
        return np.array([c is None for c in self.codes], dtype=bool)

    def refuse(self, k: int, code: Refusal, message: str) -> None:
        self.codes[k], self.messages[k] = code, message


def synthesize_many(
    library: Library,
    goals: ArrayLike,
    method: str | None = None,
    max_miss: float | None = None,
    allow_over_limits: bool = False,
    check_limits: bool = True,
    progress: bool | Progress = False,
) -> Batch:
    """Synthesize every goal ``(g, m)`` at once, with a status per goal.

    Parameters
    ----------
    library : Library
    goals : array_like, shape (g, m) or (m,)
        In the library's goal units (m).
    method : {"linear", "constant", "blend", "nearest"}, optional
        Default: the library's (``linear``).
    max_miss : float, optional
        Refuse a throw predicted to land farther than this from its goal, m; default: the library's
        (``inf`` keeps every throw, as a benchmark that measures the miss must).
    allow_over_limits : bool
        Joint-space libraries: keep a movement that exceeds a joint's speed, acceleration or jerk limit
        (``over_limits`` says which) instead of refusing it.
    check_limits : bool
        With ``allow_over_limits``, False skips the check (``over_limits`` stays empty): for benchmarks
        that measure landings only.
    progress : bool or callable
        True shows a bar (on stderr) over chunks of :data:`PROGRESS_CHUNK` goals, or a
        ``progress(iterable, desc, total)`` wrapper; the results are the same.

    Returns
    -------
    Batch
        Coefficients, timing and release states of the goals that could be synthesized; the others are
        refused with the reason.
    """
    method = _method(library, method)
    q = _queries(library, goals)
    g = len(q)
    if max_miss is not None and not (max_miss > 0):  # inf keeps every throw
        raise SynthesisError(f"max miss must be a positive number of metres (or inf), got {max_miss}")
    if progress is not False and progress is not None and g > PROGRESS_CHUNK:
        starts = range(0, g, PROGRESS_CHUNK)
        chunks = as_progress(progress)(starts, "synthesize", len(starts))
        args = (method, max_miss, allow_over_limits, check_limits)
        return _concat([synthesize_many(library, q[lo : lo + PROGRESS_CHUNK], *args) for lo in chunks])
    codes, messages, screened = library.regressor.screen(q, method)
    refusals = _Refusals(codes, messages)
    ok = refusals.open()
    reg = library.regressor
    durations = np.full(g, np.nan)
    release = np.full(g, np.nan)
    idx = np.nonzero(ok)[0]
    if idx.size == g:  # every goal open: the solve's arrays as they are (no copies of (g, N, D) arrays)
        coefficients, weights = _solve(library, q, method, refusals, idx, screened)
    else:
        weights = np.zeros((g, len(library.ids)))
        coefficients = np.full((g, *reg.rhs.shape[1:]), np.nan)
        if idx.size:
            coefficients[idx], weights[idx] = _solve(library, q[idx], method, refusals, idx, screened[idx])
    idx = np.nonzero(refusals.open())[0]
    if idx.size:
        d, r = timing_values(library, _rows(q, idx), method, _rows(weights, idx))
        good = plausible_durations(library, d)
        lo, hi = float(library.durations.min()), float(library.durations.max())
        for k in np.nonzero(~good)[0]:
            refusals.refuse(
                int(idx[k]),
                Refusal.IMPLAUSIBLE_DURATION,
                f"goal {_fmt(q[idx[k]])}: the timing function predicts a duration of {d[k]:.4g} s, more than "
                f"{DURATION_FACTOR:g}x outside the examples' {lo:.3f}..{hi:.3f} s; the goal is too far outside "
                "the examples",
            )
        durations[idx[good]] = d[good]
        if r is not None:
            release[idx[good]] = np.clip(r[good], 0.0, d[good])
    p, v = _release_states(library, q, coefficients, durations, release, refusals)
    if library.manifest.timing.aim == "flight" and library.is_throw:
        _aim(library, q, p, v, durations, release)
    landing = library.landing(p, v)
    limit = library.manifest.max_miss if max_miss is None else max_miss
    gx, gy = library.frame.goal_xy
    err = np.linalg.norm(landing - q[:, [gx, gy]], axis=1)
    for k in np.nonzero(np.isfinite(err) & ~(err <= limit))[0]:  # a throw that misses by its own prediction
        refusals.refuse(
            int(k),
            Refusal.PREDICTED_MISS,
            f"goal {_fmt(q[k])}: the synthesized throw is predicted to land {err[k] * 100:.1f} cm from it, "
            f"more than the {limit * 100:g} cm allowed (--max-miss)",
        )
    over = [""] * g
    if check_limits or not allow_over_limits:
        over = _over_limits(library, q, coefficients, durations, refusals, allow_over_limits)
    ok = refusals.open()
    for a in (coefficients, durations, release, p, v, landing):
        a[~ok] = np.nan
    return Batch(library, method, q, ok, tuple(refusals.messages), coefficients, weights, durations, release, p, v,
                 landing, tuple(over), tuple(refusals.codes))  # fmt: skip


def _over_limits(
    library: Library,
    q: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    durations: NDArray[np.float64],
    refusals: _Refusals,
    allow: bool,
) -> list[str]:
    """Per goal, the joint limits its movement exceeds (``""`` within them): each line names the joint,
    the rate, the ratio to the limit and when. Without ``allow`` such a goal is refused."""
    over = [""] * len(q)
    robot = library.manifest.space.robot
    sel = np.nonzero(refusals.open())[0]
    if robot is None or not sel.size:
        return over
    kinds = [(1, "speed", "rad/s", robot.speed_limits()), (2, "acceleration", "rad/s^2", robot.acceleration_array()),
             (3, "jerk", "rad/s^3", robot.jerk_array())]  # fmt: skip
    kinds = [k for k in kinds if k[3] is not None]
    peaks = peak_rates(library.knots, coefficients[sel], durations[sel], tuple(k[0] for k in kinds))
    names = robot.arm().joint_names
    for order, what, unit, limit in kinds:
        peak, when = peaks[order]
        ratio = peak / np.asarray(limit)[None, :]
        for i, j in zip(*np.nonzero(ratio > 1.0 + 1e-9), strict=True):
            if not over[int(sel[i])]:
                over[int(sel[i])] = (
                    f"{names[j]} {what} {peak[i, j]:.3g} {unit} is {ratio[i, j]:.2f}x its limit of "
                    f"{np.asarray(limit)[j]:.3g} at {when[i, j]:.3f} s"
                )
            else:
                over[int(sel[i])] += f"; {names[j]} {what} {ratio[i, j]:.2f}x"
    if not allow:
        for k in sel:
            if over[int(k)]:
                refusals.refuse(
                    int(k),
                    Refusal.OVER_JOINT_LIMITS,
                    f"goal {_fmt(q[k])}: the movement exceeds the arm's limits: {over[int(k)]} "
                    "(--allow-over-limits writes it anyway)",
                )
    return over


def _release_states(
    library: Library,
    q: NDArray[np.float64],
    coefficients: NDArray[np.float64],
    durations: NDArray[np.float64],
    release: NDArray[np.float64],
    refusals: _Refusals,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Hand position and velocity ``(g, 3)`` at the release of the goals not refused so far (NaN
    elsewhere and where there is no release)."""
    g = len(q)
    p, v = np.full((g, 3), np.nan), np.full((g, 3), np.nan)
    sel = np.nonzero(refusals.open() & np.isfinite(release))[0]
    if sel.size:
        p[sel], v[sel] = hand_release_states(
            library.manifest, *(_rows(a, sel) for a in (q, coefficients, durations, release))
        )
    return p, v


def _rows(a: NDArray[Any], idx: NDArray[np.intp]) -> NDArray[Any]:
    """``a[idx]``, or ``a`` itself where ``idx`` is every row in order (no copy)."""
    return a if idx.size == len(a) else a[idx]


AIM_RANGE = (0.8, 1.25)
"""Most a duration is scaled by to aim the flight; beyond, the movement would no longer be the examples'."""


def _aim(
    library: Library,
    q: NDArray[np.float64],
    p: NDArray[np.float64],
    v: NDArray[np.float64],
    durations: NDArray[np.float64],
    release: NDArray[np.float64],
) -> None:
    """Scale duration and release time (in place, release phase kept) of the goals with a release state
    ``p, v (g, 3)`` so that the ball, leaving with the hand's velocity and flying by the library's
    flight model, reaches the goal's distance along the throw; ``v`` scales with them (the position at the
    release phase does not move). A goal that no scale within :data:`AIM_RANGE` reaches keeps its timing
    (``--max-miss`` then judges it)."""
    m = library.manifest
    sel = np.nonzero(np.all(np.isfinite(v), axis=1))[0]
    if not sel.size:
        return
    gx, gy = m.frame.goal_xy
    assert m.goal_height is not None
    a = m.flight.model.speed_scale_to_reach(p[sel], v[sel], q[sel][:, [gx, gy]], m.goal_height)
    ok = np.isfinite(a) & (a >= AIM_RANGE[0]) & (a <= AIM_RANGE[1])
    k = sel[ok]
    durations[k] /= a[ok]  # velocities scale as 1 / T
    release[k] /= a[ok]
    v[k] *= a[ok, None]


def _fmt(q: NDArray[np.float64]) -> str:
    return "(" + ", ".join(f"{v:.6g}" for v in q) + ")"


def _solve(
    library: Library,
    q: NDArray[np.float64],
    method: str,
    refusals: _Refusals,
    idx: NDArray[np.intp],
    screened: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Coefficients and weights for goals that passed :func:`refusals`; a goal whose system turns out
    singular is refused alone (the rest of its chunk is solved goal by goal)."""
    reg = library.regressor
    try:
        return reg.solve(q, method, None if method == "nearest" else screened)
    except SynthesisError:
        pass
    c = np.full((len(q), *reg.rhs.shape[1:]), np.nan)
    w = np.zeros((len(q), len(library.ids)))
    for k in range(len(q)):
        try:
            ck, wk = reg.solve(q[k : k + 1], method)
            c[k], w[k] = ck[0], wk[0]
        except SynthesisError as exc:
            refusals.refuse(int(idx[k]), exc.code or Refusal.SINGULAR, str(exc))
    return c, w


def plausible_durations(library: Library, durations: ArrayLike) -> NDArray[np.bool_]:
    """``(g,)`` True where a predicted duration lies in ``[min / f, max * f]`` of the examples' durations
    (``f`` = :data:`DURATION_FACTOR`): far outside the examples a timing model extrapolates wildly."""
    lo, hi = float(library.durations.min()), float(library.durations.max())
    d = np.asarray(durations, dtype=np.float64)
    return np.asarray((d >= lo / DURATION_FACTOR) & (d <= hi * DURATION_FACTOR))


def timing_values(
    library: Library, goals: NDArray[np.float64], method: str, weights: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
    """Duration ``(g,)`` and release time ``(g,)`` (or None), s: the timing function (eq. 11), the local
    model of the ``local`` timing mode, or for ``nearest`` the nearest example's own; unchecked."""
    if method == "nearest":
        near = np.argmax(weights, axis=1)
        return library.durations[near], (library.release_times[near] if library.has_release else None)
    if library.manifest.timing.mode == "local":
        cols = [library.durations] + ([library.release_times] if library.has_release else [])
        values = library.regressor.local_values(goals, weights, np.column_stack(cols), method)
    else:
        values = library.timing(goals)
    return values[:, 0], (values[:, 1] if library.has_release else None)
