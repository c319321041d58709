"""The ``pipeline`` command: one sub-command per stage. Parsing only; the stages do the work."""

from __future__ import annotations

import gc
import math
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import click

from pipeline.core.choices import AimChoice, Fit, FrameChoice, Method, TimingChoice, values
from pipeline.errors import PipelineError


class _Number(click.ParamType):
    """A finite number in a range (click's own ranges let NaN through)."""

    def __init__(self, lo: float | None = None, hi: float | None = None, lo_open: bool = False, integer: bool = False):
        self.lo, self.hi, self.lo_open, self.integer = lo, hi, lo_open, integer
        self.name = "integer" if integer else "number"

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None) -> Any:
        if isinstance(value, int | float) and not isinstance(value, bool):
            v = value
        else:
            try:
                v = int(value) if self.integer else float(value)
            except (TypeError, ValueError):
                self.fail(f"{value!r} is not {'a whole number' if self.integer else 'a number'}", param, ctx)
        if not math.isfinite(v):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        low = self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo)
        if low or (self.hi is not None and v > self.hi):
            lo = "" if self.lo is None else (f"> {self.lo:g}" if self.lo_open else f">= {self.lo:g}")
            hi = "" if self.hi is None else f"<= {self.hi:g}"
            self.fail(f"{value!r} is out of range (must be {' and '.join(x for x in (lo, hi) if x)})", param, ctx)
        return v


POSITIVE = _Number(0, lo_open=True)
NON_NEGATIVE = _Number(0)
FINITE = _Number()
COUNT = _Number(1, integer=True)
NON_NEGATIVE_COUNT = _Number(0, integer=True)


class _InternalError(click.ClickException):
    exit_code = 3


class _Group(click.Group):
    """Turns the pipeline's own errors and OS errors into a one-line message and exit status 1; anything
    else (a bug) into one line saying so, exit status 3, never a traceback."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except PipelineError as exc:
            raise click.ClickException(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
        except MemoryError:
            raise click.ClickException("out of memory: the input asks for more than this machine has") from None
        except OSError as exc:
            where = f"{exc.filename}: " if exc.filename else ""
            raise click.ClickException(f"{where}{exc.strerror or exc}") from None
        except (click.ClickException, click.exceptions.Exit, click.exceptions.Abort, KeyboardInterrupt):
            raise
        except Exception as exc:
            text = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
            raise _InternalError(f"internal error ({type(exc).__name__}: {text}); please report it") from None


def _progress(quiet: bool) -> Any:
    """A tqdm wrapper on a terminal; silent with --quiet or without a TTY (CI, pipes)."""
    disable = quiet or not sys.stderr.isatty()

    def wrap(it: Iterable[Any], desc: str, total: int) -> Iterable[Any]:
        from tqdm import tqdm

        return tqdm(it, desc=desc, total=total, disable=disable, unit="step")

    return wrap


def _executor_options(local: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--workers`` (``local``: what it means for this machine's processes), ``--executor`` and
    ``--ray-address``, shared by the commands that run many independent tasks."""

    def add(fn: Callable[..., Any]) -> Callable[..., Any]:
        fn = click.option(
            "--workers",
            type=_Number(1, 64, integer=True),
            help=f"{local}; with --executor ray, tasks at a time [default: the cluster's CPUs].",
        )(fn)
        return _ray_options(fn)

    return add


def _ray_options(fn: Callable[..., Any]) -> Callable[..., Any]:
    fn = click.option(
        "--ray-address",
        metavar="ADDRESS",
        help="With --executor ray: the cluster to join (host:port or ray://host:port) [default: $RAY_ADDRESS, "
        "else a local Ray instance started for this run].",
    )(fn)
    return click.option(
        "--executor",
        type=click.Choice(["local", "ray"]),
        default="local",
        show_default=True,
        help="Where the tasks run: this machine's processes, or a Ray cluster (pip install 'throwlib-pipeline[ray]').",
    )(fn)


def _xy(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise click.BadParameter(f"'{text}' is not X,Y (two comma-separated numbers in metres)") from None
    return (x, y)


BALL_NAMES = ("none", "tennis", "baseball")


def _ball_options(default_help: str) -> Callable[[Any], Any]:
    """``--ball NAME`` and ``--drag K``: the ball's quadratic drag constant (1/m), by name or by value."""

    def deco(f: Any) -> Any:
        f = click.option(
            "--drag",
            type=_Number(0, 10),
            help="The ball's quadratic drag constant k = rho Cd A / (2 m), 1/m (deceleration k v^2) "
            f"[default: {default_help}].",
        )(f)
        return click.option(
            "--ball",
            type=click.Choice(BALL_NAMES),
            help="The ball, for its drag: tennis (57 g, 67 mm, Cd 0.55: k = 0.0205 1/m), baseball (145 g, 74 mm, "
            "Cd 0.35: k = 0.0062 1/m), none (drag-free).",
        )(f)

    return deco


def _drag(ball: str | None, drag: float | None) -> float | None:
    """The drag constant (1/m) given by ``--ball`` or ``--drag``, or None when neither is."""
    if ball is not None and drag is not None:
        raise click.UsageError("give --ball or --drag, not both")
    if ball is not None:
        from pipeline.core.ballistics import BALLS

        return BALLS[ball]
    return drag


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(None, "-V", "--version", package_name="throwlib-pipeline")
def cli() -> None:
    """Synthesize goal-directed movements from a library of recorded examples (Ude et al. 2010).

    \b
    Data flows one way:
      inspect FILE...     what a recording holds   -> text or --json
      ingest FILE...      recordings               -> INGESTED/ (Parquet)
      segment INGESTED    throws, releases, goals  -> DEMOS/ (Parquet)
      retarget DEMOS      hand paths -> arm joints -> DEMOS_JOINT/ (Parquet)
      simulate            designed demonstrations  -> DEMOS/ (Parquet)
      build DEMOS         common-knot library      -> LIB/ (Parquet + manifest.json)
      synthesize LIB      movement for a new goal  -> .mcap (ROS 2, opens in Foxglove)
      replay INPUT        any stage's output       -> .rrd (Rerun) or a live viewer
      report INPUT...     demonstrations/libraries -> reports/NAME/ (HTML + Markdown)
      benchmark ude2007   the paper's Tables I-II  -> reports/ude2007/
      benchmark flight    real balls (drag)        -> reports/flight/
      benchmark speed     batched vs naive solve   -> reports/bench.json
      benchmark ingest    ingest vs rosbags        -> reports/bench.json
      benchmark scale     local vs Ray ingest      -> reports/bench.json
      benchmark ik        warm vs cold-started IK  -> reports/bench.json

    Units are SI (m, s, rad), frames follow REP 103 (world: z up).
    """


@cli.command()
@click.option(
    "--grid",
    "spacing",
    type=_Number(0.03, 10.0),  # pipeline.domain.designed.MIN_SPACING_M (not imported: the CLI starts light)
    default=0.5,
    show_default=True,
    help="Spacing of the basket grid, m (0.04 gives 5151 examples; at least 0.03, so that neighbouring baskets stay "
    "distinct targets).",
)
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Folder to write.")
@click.option("--force", is_flag=True, help="Replace --out even if it is not an earlier output of this command.")
@click.option("--as-recording", is_flag=True, help="Write raw recordings (MCAP and ROS 1 bag) instead of tables.")
@click.option("--throws-per-file", type=COUNT, default=5, show_default=True, help="With --as-recording.")
@click.option(
    "--rate",
    type=_Number(1.0, 10_000.0),
    default=500.0,
    show_default=True,
    help="Mocap frame rate, Hz (--as-recording).",
)
@click.option("--noise-mm", type=_Number(0.0, 1000.0), default=1.5, show_default=True, help="Marker noise (std), mm.")
@click.option(
    "--gaps",
    type=_Number(0, 100, integer=True),
    default=1,
    show_default=True,
    help="Occlusion gaps of the hand per throw.",
)
@click.option(
    "--misses", type=NON_NEGATIVE_COUNT, default=0, show_default=True, help="Throws per file that miss the basket."
)
@click.option(
    "--format",
    "formats",
    type=click.Choice(["mcap", "bag", "both", "robot", "c3d", "csv"]),
    default="both",
    show_default=True,
    help="mcap/bag/both: mocap on /tf; robot: the shipped arm's own JointState log (500 Hz by --rate) with the "
    "ball, the basket and the gripper opening, as an MCAP with its URDF and map (no marker noise or gaps); c3d: "
    "a C3D per session (ezc3d); csv: a Motive-style CSV export per session.",
)
@click.option(
    "--bag-files", type=NON_NEGATIVE_COUNT, help="Write ROS 1 bags of the first N sessions only [default: all]."
)
@click.option(
    "--ball-down",
    type=click.Choice(["vanish", "lie", "bounce"]),
    default="vanish",
    show_default=True,
    help="With --as-recording: once down, the ball's marker is lost, or it lies where it landed, or bounces.",
)
@click.option(
    "--robot",
    "robot_layout",
    type=click.Choice(["area", "line"]),
    help="Design joint-space throws the arm executes within its velocity and acceleration limits: 'line', the "
    "paper's robot experiment (five baskets along a line, its distances scaled to the arm's reach), or 'area' "
    "(5 x 5 baskets in front of the arm); prints the arm's largest release speed and reach.",
)
@click.option("--urdf", type=click.Path(path_type=Path), help="With --robot: another arm [default: the shipped one].")
@click.option(
    "--limits", type=click.Path(path_type=Path), help="With --robot: its joint_limits.yaml [default: the shipped one]."
)
@click.option("--seed", type=int, default=0, show_default=True)
@_ball_options("none, drag-free as in the paper")
def simulate(
    spacing: float,
    out: Path,
    as_recording: bool,
    throws_per_file: int,
    rate: float,
    noise_mm: float,
    gaps: int,
    misses: int,
    formats: str,
    bag_files: int | None,
    ball_down: str,
    robot_layout: str | None,
    urdf: Path | None,
    limits: Path | None,
    seed: int,
    force: bool,
    ball: str | None,
    drag: float | None,
) -> None:
    """Designed throwing demonstrations of the paper's simulation (§IV-A), or with --robot of its robot
    experiment (§IV-B) within an arm's joint limits.

    One throw per basket on a grid over the 4 x 2 m area with lower-left corner (1.2, 0.1) m, thrown
    by an arm at (-0.5, 0.1) m; hand path sampled at 500 Hz. --grid 1.0, 0.5 and 0.25 give the
    paper's 15, 45 and 153 examples.

    With --as-recording the throws are written as a lab would record them: continuous sessions
    with rest between throws, hand and ball on /tf (mocap frame on /tf_static), the basket as a
    PointStamped, marker noise and occlusion gaps; plus topic_map.toml and truth.json.

    --ball or --drag throw a real ball: it flies with air drag (the thrower aims for it, so it still
    lands in the basket), in the recordings and in the designed demonstrations.
    """
    from pipeline import simulate as stage
    from pipeline.core.throw_design import ThrowScenario

    scenario = ThrowScenario(drag=_drag(ball, drag) or 0.0)
    if robot_layout is not None and scenario.drag:
        raise click.UsageError("--ball and --drag apply to the designed throws and recordings, not to --robot")
    if robot_layout is not None:
        demos, design, rejected = stage.run_robot(out, robot_layout, urdf, limits, force)
        click.echo(
            f"wrote {len(demos)} joint-space throws within the arm's limits to {out}: largest release speed "
            f"{design.max_speed:.2f} m/s within {design.margin:.0%} of its joint speeds, reach "
            f"{design.reach(demos.goal_height or 0.0):.2f} m from its base"
            + (f"; {len(rejected)} goal(s) out of reach ({rejected[0][1]})" if rejected else "")
        )
        return
    if not as_recording:
        demos = stage.run(spacing, out, force, scenario)
        click.echo(f"wrote {len(demos)} demonstrations to {out}")
        return
    from pipeline.core.session import SessionOptions

    robot = formats == "robot"
    options = SessionOptions(
        rate_hz=rate,
        noise_m=0.0 if robot else noise_mm / 1000,
        gaps=0 if robot else gaps,
        misses=tuple(range(1, 1 + 2 * misses, 2)),
        ball_down=ball_down,
    )
    if robot:
        paths = stage.simulate_robot_recordings(spacing, out, throws_per_file, options, seed, scenario, force)
        click.echo(f"wrote {len(paths)} robot recording(s), the arm's URDF, topic_map.toml and truth.json to {out}")
        return
    if formats in ("c3d", "csv"):
        paths = stage.simulate_recordings(
            spacing, out, throws_per_file, options, (formats,), seed, scenario, force=force
        )
        click.echo(f"wrote {len(paths)} {formats.upper()} export(s), topic_map.toml and truth.json to {out}")
        return
    fmt = ("mcap", "bag") if formats == "both" else (formats,)
    paths = stage.simulate_recordings(
        spacing, out, throws_per_file, options, fmt, seed, scenario, bag_files=bag_files, force=force
    )
    click.echo(f"wrote {len(paths)} recording(s), topic_map.toml and truth.json to {out}")


@cli.command()
@click.argument("ingested", type=click.Path(path_type=Path))
@click.option(
    "--out", required=True, help="Demonstrations folder to write (a path, or a URI such as s3://bucket/demos)."
)
@click.option("--force", is_flag=True, help="Replace --out even if it is not an earlier output of this command.")
@click.option("--v-on", type=POSITIVE, default=0.5, show_default=True, help="Hand speed that starts a movement, m/s.")
@click.option("--v-off", type=POSITIVE, default=0.1, show_default=True, help="Hand speed of rest, m/s.")
@click.option("--min-rest", type=POSITIVE, default=0.15, show_default=True, help="Rest that ends a movement, s.")
@click.option("--min-peak-speed", type=POSITIVE, default=1.5, show_default=True, help="Slower movements are no throws.")
@click.option(
    "--min-duration", type=POSITIVE, default=0.25, show_default=True, help="Shorter movements are no throws, s."
)
@click.option(
    "--margin", type=NON_NEGATIVE, default=0.05, show_default=True, help="Rest kept on each side of a throw, s."
)
@click.option(
    "--max-gap",
    type=NON_NEGATIVE,
    default=0.15,
    show_default=True,
    help="Longest occlusion gap bridged in a throw, s (a gap that hides the release always rejects it).",
)
@click.option("--basket-height", type=FINITE, help="Basket-opening height, m, when no target is tracked.")
@click.option("--hit-radius", type=POSITIVE, default=0.15, show_default=True, help="Landing within this is a hit, m.")
@click.option("--relabel-misses/--keep-miss-goals", default=True, show_default=True,
              help="A miss keeps the point where it landed as its goal.")  # fmt: skip
@click.option("--only-hits", is_flag=True, help="Drop misses.")
@click.option("--base", help="Thrower's vertical axis X,Y in m [default: estimated from the throw directions].")
@click.option(
    "--goals-table",
    type=click.Path(path_type=Path),
    help="CSV/Parquet of goals: recording_id with throw (index) or start_s,end_s; basket_x, basket_y "
    "[, basket_height_m], m. For recordings that track neither basket nor ball.",
)
@click.option("--smooth", type=POSITIVE, default=0.1, show_default=True,
              help="Savitzky-Golay window for the examples' hand positions and velocities, s.")  # fmt: skip
@click.option("--joint-smooth", type=POSITIVE, default=0.01, show_default=True,
              help="Savitzky-Golay window for a robot's own joint log (a map with [robot]), s.")  # fmt: skip
@_ball_options("fitted to the tracked ball's flights, drag-free where none is tracked")
@_executor_options("Processes, each task reading one recording's partitions [default: this process alone]")
def segment(
    ingested: Path,
    out: str,
    v_on: float,
    v_off: float,
    min_rest: float,
    min_peak_speed: float,
    min_duration: float,
    margin: float,
    max_gap: float,
    basket_height: float | None,
    hit_radius: float,
    relabel_misses: bool,
    only_hits: bool,
    base: str | None,
    goals_table: Path | None,
    smooth: float,
    joint_smooth: float,
    force: bool,
    ball: str | None,
    drag: float | None,
    workers: int | None,
    executor: str,
    ray_address: str | None,
) -> None:
    """Cut throws out of ingested continuous recordings -> demonstrations (Parquet) + report.md.

    A throw is a movement of the hand from rest to rest (speed hysteresis) fast and long enough.
    Release time: a release event if mapped; else where the ball leaves the hand (its ballistic
    flight, fitted, meets the hand with the hand's velocity); else the hand's peak speed (an
    estimate). Goal: the tracked target during the throw, else where the ball flight descends
    through --basket-height. Outcome from the observed flight: hit, or a miss relabeled with where
    it landed (--relabel-misses) or dropped (--only-hits).

    The ball's air drag is fitted to its tracked free flights (one quadratic drag constant for the
    set, with its standard error; drag-free when it is statistically zero or no ball is tracked) and
    used for the landings here and by build, synthesize and report; report.md lists each flight's
    residual about the model. --ball or --drag give the drag instead.
    """
    from pipeline import segment as stage

    options = stage.SegmentOptions(
        v_on=v_on,
        v_off=v_off,
        min_rest_s=min_rest,
        min_peak_speed=min_peak_speed,
        min_duration_s=min_duration,
        margin_s=margin,
        max_gap_s=max_gap,
        basket_height=basket_height,
        hit_radius=hit_radius,
        relabel_misses=relabel_misses,
        only_hits=only_hits,
        base_xy=_xy(base),
        goals_table=goals_table,
        smooth_s=smooth,
        joint_smooth_s=joint_smooth,
        drag=_drag(ball, drag),
    )
    from pipeline.io.uri import is_uri

    where = out if is_uri(out) else Path(out)
    demos, report = stage.run(ingested, where, options, force, executor, workers, ray_address)
    click.echo(
        f"wrote {len(demos)} throws to {out} ({len(report.rejected)} candidates rejected, "
        f"{sum(o == 'relabeled' for o in demos.outcomes)} misses relabeled); see {out.rstrip('/')}/report.md"
    )


@cli.command()
@click.argument("demos", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Joint-space demonstrations to write.")
@click.option("--force", is_flag=True, help="Replace --out even if it is not an earlier output of this command.")
@click.option("--urdf", type=click.Path(path_type=Path), help="Robot model [default: the shipped 7-DoF arm].")
@click.option("--ee-frame", default="hand", show_default=True, help="Frame of the hand in the URDF.")
@click.option("--base", help="Base X,Y,Z[,YAW] in world (m, deg) [default: hung upside down above the shoulder].")
@click.option("--upright", is_flag=True, help="The base stands upright (default: hung upside down).")
@click.option("--anchor", help="Human shoulder X,Y,Z (m): map demonstrations into the robot's workspace.")
@click.option("--scale", type=POSITIVE, default=1.0, show_default=True, help="Arm-length scale of that mapping.")
@click.option(
    "--max-residual", type=POSITIVE, default=1e-3, show_default=True, help="Reject examples IK misses by more, m."
)
@click.option("--keep-recorded-goals", is_flag=True, help="Index by the recorded goal, not the achieved one.")
@click.option(
    "--accel-limits",
    help="Joint acceleration limits A1,...,An (rad/s^2) to check against [default: the limits file's].",
)
@click.option(
    "--limits",
    type=click.Path(path_type=Path),
    help="ros2_control joint_limits.yaml (velocity, acceleration, jerk) [default: the shipped arm's, "
    "pipeline/robots/arm7_limits.yaml, with its URDF; none with another URDF].",
)
@click.option(
    "--rest-heading",
    type=FINITE,
    help="Goal heading (deg about z from the base) the rest posture is meant for [default: mount yaw - 90].",
)
@_executor_options("Processes, one IK task per example [default: this process alone]")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def retarget(
    demos: Path,
    out: Path,
    urdf: Path | None,
    ee_frame: str,
    base: str | None,
    upright: bool,
    anchor: str | None,
    scale: float,
    max_residual: float,
    keep_recorded_goals: bool,
    accel_limits: str | None,
    limits: Path | None,
    rest_heading: float | None,
    workers: int | None,
    executor: str,
    ray_address: str | None,
    quiet: bool,
    force: bool,
) -> None:
    """Cartesian demonstrations -> joint-space demonstrations of a 7-DoF arm (Pinocchio IK).

    Damped least squares on the frame Jacobian, warm-started along each trajectory, joint limits
    respected, a null-space pull towards a rest posture turned (by the first joint) towards each
    example's goal, so every goal direction resolves redundancy the same way. Each example is
    indexed by the goal the robot's own movement achieves (forward kinematics and Jacobian at the
    release, ballistic flight). Writes beside the demonstrations: report.md (worst IK residual,
    joint speed and acceleration use, every limit exceeded, rejected examples with the reason),
    ik_examples/ik_samples/ik_rejected.parquet (schemas/retargeting.json) and robot.urdf.
    """
    import math

    from pipeline import retarget as stage
    from pipeline.core.kinematics import DEFAULT_MOUNT_YAW, DEFAULT_URDF
    from pipeline.domain.retargeting import RetargetOptions

    base_xyz, yaw = None, DEFAULT_MOUNT_YAW
    if base is not None:
        try:
            vals = [float(v) for v in base.split(",")]
        except ValueError:
            raise click.BadParameter(f"'{base}' is not X,Y,Z[,YAW]") from None
        if len(vals) not in (3, 4):
            raise click.BadParameter(f"'{base}' is not X,Y,Z[,YAW]")
        base_xyz = (vals[0], vals[1], vals[2])
        yaw = math.radians(vals[3]) if len(vals) == 4 else yaw
    anchor_xyz = None
    if anchor is not None:
        try:
            ax, ay, az = (float(v) for v in anchor.split(","))
        except ValueError:
            raise click.BadParameter(f"'{anchor}' is not X,Y,Z") from None
        anchor_xyz = (ax, ay, az)
    accel = None
    if accel_limits is not None:
        try:
            accel = tuple(float(v) for v in accel_limits.split(","))
        except ValueError:
            raise click.BadParameter(f"'{accel_limits}' is not a comma-separated list of numbers") from None
    options = RetargetOptions(
        acceleration_limits=accel,
        limits=limits,
        rest_heading=None if rest_heading is None else math.radians(rest_heading),
        urdf=urdf or DEFAULT_URDF,
        ee_frame=ee_frame,
        base=base_xyz,
        yaw=yaw,
        inverted=not upright,
        anchor=anchor_xyz,
        scale=scale,
        max_residual=max_residual,
        index_by_achieved=not keep_recorded_goals,
    )
    joint, report = stage.run(demos, out, options, _progress(quiet), force, executor, workers, ray_address)
    worst = max(r["max_residual_m"] for r in report.rows)
    click.echo(
        f"wrote {len(joint)} joint-space demonstrations to {out} ({len(report.rejected)} rejected), "
        f"worst IK residual {worst * 1000:.4f} mm, "
        f"{sum(bool(r['limits'].exceeded) for r in report.rows)} exceeding a joint limit; see {out / 'report.md'}"
    )


@cli.command()
@click.argument("demos", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Library folder to write.")
@click.option("--force", is_flag=True, help="Replace --out even if it is not an earlier output of this command.")
@click.option(
    "--fit",
    type=click.Choice(values(Fit)),
    default="pos+vel",
    show_default=True,
    help="Data rows of the fits and of eq. (6): positions (Table II) or positions and velocities (Table I).",
)
@click.option(
    "--frame",
    type=click.Choice(values(FrameChoice)),
    default="auto",
    show_default=True,
    help="Store trajectories turned to face their goal about the thrower's vertical axis (goal_facing), or as "
    "recorded (world); auto: goal_facing for Cartesian demonstrations with a known base.",
)
@click.option("--pivot", help="Thrower's vertical axis X,Y in m for goal_facing [default: the demonstrations' base].")
@click.option("--tolerance", type=POSITIVE, help="Knot tolerance, m [default: 1e-4 for pos, 2e-4 for pos+vel].")
@click.option("--velocity-weight", type=NON_NEGATIVE, default=0.01, show_default=True, help="Weight of velocity rows.")
@click.option(
    "--max-knots",
    type=_Number(0, 10_000, integer=True),
    default=120,
    show_default=True,
    help="Most interior knots to insert.",
)
@click.option(
    "--kernel-neighbors",
    type=COUNT,
    help="Kernel radius = 2 x distance to the k-th nearest target (1: the paper) [default: from the goals: 1 for "
    "a regular design, 3 for scattered goals].",
)
@click.option(
    "--timing",
    type=click.Choice(values(TimingChoice)),
    default="auto",
    show_default=True,
    help="Duration/release time: tensor B-spline of the goal (the paper), the trajectory's own local model, or "
    "auto: spline when it fits the examples' timings to 1 ms, else local.",
)
@click.option(
    "--aim",
    type=click.Choice(values(AimChoice)),
    default="auto",
    show_default=True,
    help="flight: scale each synthesized duration (shape and release phase kept) so that the released ball "
    "reaches the goal's distance along the throw; none: the timing model's duration (the paper); auto: flight "
    "for throws.",
)
@click.option(
    "--max-miss",
    type=POSITIVE,
    default=0.05,
    show_default=True,
    help="Synthesis refuses a throw predicted to land farther than this from its goal, m.",
)
def build(
    demos: Path,
    out: Path,
    fit: str,
    frame: str,
    pivot: str | None,
    tolerance: float | None,
    velocity_weight: float,
    max_knots: int,
    kernel_neighbors: int | None,
    timing: str,
    aim: str,
    max_miss: float,
    force: bool,
) -> None:
    """Build a common-knot library from a demonstrations folder (§III-A, §III-C).

    Knots are inserted one at a time where the fit of all examples is worst until every sample is
    within the tolerance; the library stores each example's normal equations so that synthesis
    for any goal is one small solve, and the timing function (duration and release time as a
    tensor-product B-spline of the goal).
    """
    from pipeline import build as stage
    from pipeline.domain.library import BuildOptions

    options = BuildOptions(
        fit=Fit(fit),
        frame=FrameChoice(frame),
        pivot=_xy(pivot),
        tolerance=tolerance,
        velocity_weight=velocity_weight,
        max_interior_knots=max_knots,
        kernel_neighbors=kernel_neighbors,
        timing=TimingChoice(timing),
        max_miss=max_miss,
        aim=AimChoice(aim),
    )
    lib = stage.run(demos, out, options, force)
    f = lib.manifest.fit
    state = "converged" if f.converged else f"NOT converged ({f.stopped_because})"
    click.echo(
        f"wrote library of {len(lib.ids)} examples to {out}: {len(lib.knots) - 12} interior knots, "
        f"max fit error {f.max_error:.3g} ({state})"
    )
    for name, why in (lib.manifest.choices or {}).items():
        click.echo(f"  {name} = {why}")
    for line in (stage.limits_line(lib), stage.uncertainty_line(lib)):
        if line is not None:
            click.echo(f"  {line}")
    if not f.converged:
        click.echo(f"warning: knot extraction stopped: {f.stopped_because}", err=True)


@cli.command()
@click.argument("library", type=click.Path(path_type=Path))
@click.option("--goal", help="Goal, comma-separated in the library's goal dimensions, e.g. 3.1,1.25 (m).")
@click.option("--goals", "goals_file", type=click.Path(path_type=Path), help="Text/CSV file, one goal per line.")
@click.option(
    "--out", type=click.Path(path_type=Path), help="MCAP file (--goal) or folder of them plus an index (--goals)."
)
@click.option("--force", is_flag=True, help="Replace --out even if it is not an earlier output of this command.")
@click.option(
    "--table",
    "table_out",
    type=click.Path(path_type=Path),
    help="With --goals: write the index table (Parquet: goal, status, reason, timing, release, landing) here; "
    "without --out no MCAP is written (maps over many goals).",
)
@click.option(
    "--method",
    type=click.Choice(values(Method)),
    help="Regression method [default: the library's, linear].",
)
@click.option(
    "--max-miss",
    type=POSITIVE,
    help="Refuse a throw predicted to land farther than this from its goal, m [default: the library's, 0.05].",
)
@click.option(
    "--trajectory-out",
    type=click.Path(path_type=Path),
    help="With --goal, joint-space libraries: also write the joints as a FollowJointTrajectory goal (YAML, as "
    "`ros2 action send_goal` reads it; header.stamp 0: start on receipt).",
)
@click.option(
    "--trajectory-rate",
    type=_Number(1.0, 2000.0),
    help="Points per second of the --trajectory-out goal [default: 100 Hz, halved while the YAML would exceed "
    "64 KB]; its head states the controller's interpolation error between the points.",
)
@click.option(
    "--start-time",
    default="now",
    show_default=True,
    help="Stamps (= log times) start here: 'now', or seconds since the epoch (0: from zero).",
)
@click.option(
    "--allow-over-limits",
    is_flag=True,
    help="Joint-space libraries: write a movement that exceeds a joint's speed, acceleration or jerk limit "
    "(flagged in the metadata) instead of refusing it.",
)
@_executor_options(
    "With --goals: processes writing the MCAP files, this one included [default: one per core, each "
    "further one for at least 32 goals]; the files are the same bytes however many write them"
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def synthesize(
    library: Path,
    goal: str | None,
    goals_file: Path | None,
    out: Path | None,
    table_out: Path | None,
    method: str | None,
    max_miss: float | None,
    trajectory_out: Path | None,
    trajectory_rate: float | None,
    start_time: str,
    allow_over_limits: bool,
    workers: int | None,
    executor: str,
    ray_address: str | None,
    quiet: bool,
    force: bool,
) -> None:
    """Synthesize the movement for a new goal and write it as MCAP (ROS 2 messages, frame world).

    Topics: /synthesized/hand (PoseStamped), /synthesized/hand_velocity (TwistStamped),
    /synthesized/release (PointStamped) and /synthesized/release_time (when the gripper must open),
    /synthesized/ball (predicted flight), /goal, /markers (MarkerArray: basket, hand path, release,
    flight) and /tf; joint-space libraries add /synthesized/joint_states, /synthesized/joint_trajectory
    (trajectory_msgs/JointTrajectory), the arm's links on /tf and its URDF. A metadata record
    'synthesis' holds the method, timing and contributing examples.

    With --goals FILE every good goal gets its own MCAP in the --out folder, listed with every refused
    or invalid line in index.parquet and index.csv (schemas/synthesis_index.json, one flat row per goal
    with a refusal code); the command exits 1 when any goal was refused, after writing the others, since
    the folder then lacks its file. --table alone maps an area: refused goals are rows (and counted by
    code), and it exits 0.
    """
    from pipeline import synthesize as stage

    if (goal is None) == (goals_file is None):
        raise click.UsageError("give exactly one of --goal or --goals")
    if executor != "local" and goals_file is None:
        raise click.UsageError("--executor ray goes with --goals (one goal is one task)")
    options = stage.SynthesisOptions(
        Method(method) if method else None, max_miss, allow_over_limits, stage.parse_start_time(start_time), force
    )
    if trajectory_out is not None and goal is None:
        raise click.UsageError("--trajectory-out goes with --goal (one movement)")
    if trajectory_rate is not None and trajectory_out is None:
        raise click.UsageError("--trajectory-rate goes with --trajectory-out")
    if goal is not None:
        if out is None or table_out is not None:
            raise click.UsageError("--goal writes one MCAP: give --out FILE.mcap (and no --table)")
        from pipeline.domain.library import Library

        lib = Library.load(library)
        movement = stage.run_one(
            library, stage.parse_goal(goal, len(lib.manifest.goal_names)), out, options, trajectory_out, lib,
            trajectory_rate,
        )  # fmt: skip
        click.echo(f"wrote {out}: {movement.describe()}" + (f"; and {trajectory_out}" if trajectory_out else ""))
        return
    assert goals_file is not None
    if out is None and table_out is None:
        raise click.UsageError("--goals needs --out DIR (MCAP files and their index) and/or --table OUT.parquet")
    res = stage.run_many(library, goals_file, out, options, table_out, _progress(quiet), workers,
                         executor=executor, ray_address=ray_address)  # fmt: skip
    where = ", ".join(str(p) for p in (out, table_out) if p is not None)
    kinds = ", ".join(f"{n} {code}" for code, n in res.refusal_counts().items())
    click.echo(
        f"wrote {where}: {res.n_goals} goal(s), {res.written} MCAP file(s), {len(res.refused)} refused"
        + (f" ({kinds})" if kinds else "")
    )
    for line in res.refused[:20]:
        click.echo(f"refused: {line}", err=True)
    if len(res.refused) > 20:
        click.echo(f"refused: ... and {len(res.refused) - 20} more (see the index table)", err=True)
    if res.refused and out is not None:  # a folder that lacks a goal's file is incomplete; a table is a map
        raise click.ClickException(f"{goals_file}: {len(res.refused)} of {res.n_goals} goal(s) refused, no file")


@cli.command("inspect")
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print a JSON document instead of text.")
@click.option(
    "--write-map", type=click.Path(path_type=Path), help="Write a starting topic map (TOML) for the first file."
)
def inspect_cmd(paths: tuple[Path, ...], as_json: bool, write_map: Path | None) -> None:
    """What is inside recordings (MCAP, ROS 1 .bag, ROS 2 bag folders; C3D, BVH, ASF/AMC, mocap CSV).

    Per topic: message type, encoding, count (every message the file holds, decodable or not),
    time span, mean rate and header-stamp problems (zero, non-monotonic, duplicate); the TF
    frames with their parents; a file cut short is listed up to the cut and marked truncated.
    Motion-capture exports: frames, rate, duration, units, up axis, and every marker or skeleton
    segment with its valid samples.
    Exits 1 if any file could not be read at all.
    """
    import json as _json

    from pipeline import inspection as stage

    files, skipped = stage.collect(list(paths))
    for q, why in skipped:
        click.echo(f"skipped {q}: {why}", err=True)
    if not files:
        raise click.ClickException(
            f"{', '.join(map(str, paths))}: nothing readable ({len(skipped)} file(s) skipped: no recording or "
            "motion-capture export)"
        )
    summaries = [stage.inspect_file(p) for p in files]
    if as_json:
        shown = [{**s, "robot_description": {k: v for k, v in s["robot_description"].items() if k != "text"}}
                 if "robot_description" in s else s for s in summaries]  # fmt: skip
        click.echo(_json.dumps({"files": shown}, indent=2))
    else:  # a file that could not be read is said once, as the error below
        for s in summaries:
            if "error" not in s:
                click.echo(stage.format_text(s))
    if write_map is not None and summaries and ("topics" in summaries[0] or "points" in summaries[0]):
        from pipeline.io.atomic import OutputError, check_output, write_text_atomic

        urdf_name = None
        desc = summaries[0].get("robot_description")
        urdf = write_map.parent / (write_map.stem + ".urdf")
        try:  # never over an input or a user's file: only over a map (and URDF) this command wrote before
            check_output(write_map, "topic map", files, False, stage.is_proposed_map)
            if desc is not None:
                check_output(urdf, "URDF", files, False, lambda q: q.read_text(errors="replace") == desc["text"])
        except OutputError as exc:
            raise click.ClickException(str(exc).replace("--out", "--write-map")) from None
        if desc is not None:  # a robot's log carries its URDF: written beside the map, which names it
            write_text_atomic(urdf, desc["text"])
            urdf_name = urdf.name
            click.echo(f"wrote {urdf} (the URDF on {desc['topic']})", err=True)
        write_text_atomic(write_map, stage.suggest_map(summaries[0], urdf_name))
        click.echo(f"wrote {write_map}", err=True)
    # the message names the file it is about (an AMC's skeleton may be the ASF beside it)
    failed = [s["error"] if ": " in s["error"] else f"{s['path']}: {s['error']}" for s in summaries if "error" in s]
    for line in failed[:-1]:
        click.echo(f"Error: {line}", err=True)
    if failed:
        raise click.ClickException(failed[-1])


@cli.command()
@click.argument("inputs", nargs=-1, required=True)
@click.option("--map", "map_path", type=click.Path(path_type=Path), required=True, help="Topic map (TOML).")
@click.option("--out", required=True, help="Ingested folder to write (a path, or a URI such as s3://bucket/ingested).")
@click.option("--force", is_flag=True, help="Replace --out even if it is not an earlier output of this command.")
@click.option("--keep-going", is_flag=True, help="Ingest every good recording and list the bad ones.")
@_executor_options("Parallel processes [default: one per core, at most one per file]")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def ingest(
    inputs: tuple[str, ...],
    map_path: Path,
    out: str,
    keep_going: bool,
    workers: int | None,
    executor: str,
    ray_address: str | None,
    quiet: bool,
    force: bool,
) -> None:
    """Recordings (MCAP, ROS 1 .bag, ROS 2 bag folders; files or folders of them) -> canonical Parquet.

    \b
    The topic map (TOML) names a topic per role and, for TF topics, the child frame:
      world_frame = "world"
      [hand]                       # required: the throwing hand / end effector
      topic = "/tf"
      child_frame = "mocap/right_hand"
      [ball]
      topic = "/vicon/ball/ball"
      [target]
      topic = "/basket/position"
    and optionally [joints] (JointState) and [release] (an event topic), each with a topic.
    Positions (PoseStamped, PointStamped, TransformStamped, Vector3Stamped, Odometry, TF) are
    resolved into world_frame through /tf and /tf_static. Time: header stamps, or log times with
    time = "log" or when all stamps are zero. Every message is used or counted as skipped with a
    reason (report.md, accounting/); gaps are reported, never filled.

    \b
    Every table is Hive-partitioned by recording (positions/recording=ID/part-0.parquet), so that
    DuckDB, Polars and Arrow read one recording without the others. One task per recording, on this
    machine's processes or a Ray cluster (--executor ray). A recording that fails is listed with its
    reason and the others go on; a rerun (after a failure, a kill, or over an earlier --out) reuses
    every recording whose file, content hash and options are unchanged, and reads only the rest.
    Inputs and --out may be URIs (s3://, gs://, file://: whatever pyarrow.fs reaches): each task copies
    its recording from there, and the folder is uploaded when complete, its dataset card last.
    """
    from pipeline import ingest as stage
    from pipeline.io.topic_map import TopicMap
    from pipeline.io.uri import is_uri

    topic_map = TopicMap.load(map_path)
    where: list[Path | str] = [p if is_uri(p) else Path(p) for p in inputs]
    res = stage.run(where, topic_map, out if is_uri(out) else Path(out), keep_going, workers, _progress(quiet),
                    force=force, map_path=map_path, executor=executor, ray_address=ray_address)  # fmt: skip
    read = sum(r.messages_read for r in res.done)
    used = sum(r.messages_used for r in res.done)
    reused = f" ({res.reused} reused from an earlier run)" if res.reused else ""
    click.echo(f"wrote {out}: {len(res.done)} recording(s){reused}, {read} messages read, {used} used, "
               f"{read - used} skipped")  # fmt: skip
    for e in res.errors:
        click.echo(f"failed: {e}", err=True)


@cli.command()
@click.argument("source", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), help="Rerun recording (.rrd) to write.")
@click.option("--force", is_flag=True, help="Replace --out even if it is not an earlier output of this command.")
@click.option("--spawn", is_flag=True, help="Open the Rerun viewer instead of writing a file.")
@click.option("--map", "map_path", type=click.Path(path_type=Path), help="Topic map (TOML) for a raw recording.")
@click.option(
    "--throws",
    type=click.Path(path_type=Path),
    help="With a recording or ingested folder: the demonstrations `pipeline segment` wrote from it (its throws).",
)
def replay(
    source: Path, out: Path | None, spawn: bool, map_path: Path | None, throws: Path | None, force: bool
) -> None:
    """Look at any stage's output in Rerun: a 3-D scene in world (z up, m) on a timeline in seconds.

    SOURCE is a raw recording (.mcap, .bag, ROS 2 bag folder; needs --map), an ingested folder, a
    demonstrations folder (Cartesian or joint space), a library folder, or a synthesized .mcap. A
    recording or ingested folder shows the tracks; --throws DEMOS adds the throws your `segment` run
    found in it (replay never re-runs a stage). Each throw is its own entity (hand path and
    position, basket, release point and velocity, the ball's flight after release, the arm for
    joint space) with its hand speed and joint angles plotted.
    Open the file with `rerun FILE.rrd`.
    """
    from pipeline import replay as stage

    if out is None and not spawn:
        raise click.UsageError("give --out FILE.rrd or --spawn")
    if out is not None and out.suffix != ".rrd":
        raise click.BadParameter(f"'{out}' should end in .rrd", param_hint="--out")
    scene = stage.run(source, None if spawn else out, map_path, spawn, throws, force)
    where = "the viewer" if spawn else str(out)
    click.echo(f"wrote {len(scene.throws)} movement(s) of {scene.kind} {source} to {where}")
    for note in scene.notes:
        click.echo(f"note: {note}")


@cli.command()
@click.argument("inputs", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), required=True, help="Report folder, e.g. reports/NAME/.")
@click.option("--force", is_flag=True, help="Replace --out even if it is not an earlier output of this command.")
@click.option(
    "--loo",
    type=click.Choice(["auto", "refit", "shared", "off"]),
    default="auto",
    show_default=True,
    help="Leave-one-out: rebuild each fold from the demonstrations (refit), keep the library's knots and fits "
    "(shared), refit when the demonstrations are at hand (auto), or skip it.",
)
@click.option("--benchmark", "bench", type=click.Path(path_type=Path), help="`benchmark ude2007` folder to include.")
@click.option("--fit", type=click.Choice(values(Fit)), default="pos+vel", show_default=True,
              help="For demonstrations inputs: as `build --fit`.")  # fmt: skip
@click.option("--kernel-neighbors", type=COUNT, help="As `build --kernel-neighbors` [default: from the goals].")
@click.option("--timing", type=click.Choice(values(TimingChoice)), default="auto", show_default=True,
              help="As `build --timing`.")  # fmt: skip
@click.option("--aim", type=click.Choice(values(AimChoice)), default="auto", show_default=True,
              help="As `build --aim`.")  # fmt: skip
@click.option("--propose", type=_Number(0, 100, integer=True), default=5, show_default=True,
              help="Goals to propose for the next demonstrations (0: none).")  # fmt: skip
@_executor_options(
    "Leave-one-out: processes for the folds that leave the shared knot search [default: this process alone]"
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def report(
    inputs: tuple[Path, ...],
    out: Path,
    loo: str,
    bench: Path | None,
    fit: str,
    kernel_neighbors: int | None,
    timing: str,
    aim: str,
    propose: int,
    workers: int | None,
    executor: str,
    ray_address: str | None,
    quiet: bool,
    force: bool,
) -> None:
    """HTML page + Markdown summary for demonstration sets or libraries, side by side.

    Each INPUT is a demonstrations folder (a library is built from it with --fit, --kernel-neighbors,
    --timing, as `build` would) or a library folder. Per set: recordings, throws found and rejected
    (with the reasons), release detection, rates and gaps (from `segment`); velocity profiles with
    the common knots (Fig. 2); the timing function over the goal area (Figs. 4/7); fit residuals; IK
    residuals and joint-limit use (from `retarget`); a coverage map of where synthesis is supported,
    extrapolated or refused; leave-one-out cross-validation for every method (each example
    synthesized from the others: trajectory difference, timing errors, landing error of the thrown
    ball; no simulator involved); how sure synthesis is (the 90 % landing radius and its calibration on
    the held-out throws) and where to demonstrate next (next_goals.csv, a goals file). Writes
    OUT/index.html (figures as PNG beside it), summary.md, loo.parquet (schemas/evaluation.json) and,
    with leave-one-out, evaluation.mcap (every fold for replay, schemas/evaluation_mcap.json) with a
    Foxglove layout (evaluation.layout.json) and evaluation.rrd for Rerun.
    """
    from pipeline import report as stage
    from pipeline.domain.library import BuildOptions

    options = stage.ReportOptions(
        loo=loo,
        build=BuildOptions(
            fit=Fit(fit), kernel_neighbors=kernel_neighbors, timing=TimingChoice(timing), aim=AimChoice(aim)
        ),
        benchmark=bench,
        propose=propose,
    )
    sets = stage.run(list(inputs), out, options, _progress(quiet), force, executor, workers, ray_address)
    for s in sets:
        click.echo(s.headline())
    click.echo(f"wrote {out / 'index.html'} and {out / 'summary.md'}")


@cli.group()
def benchmark() -> None:
    """Benchmarks: the paper's protocol (ude2007), real balls (flight), where to demonstrate next (next) and speed."""


@benchmark.command("ude2007")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/ude2007"), show_default=True)
@click.option("--grids", default="1.0,0.5,0.25", show_default=True, help="Training grid spacings, m.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option(
    "--profile",
    "profile_out",
    type=click.Path(path_type=Path),
    help="Also write where the time goes (cProfile of the heaviest condition, run again in one process) here.",
)
@click.option(
    "--bench",
    "bench_out",
    type=click.Path(path_type=Path),
    help="Also add the protocol's wall time (beside the conditions' serial time) to this benchmark results file.",
)
def bench_ude2007(out: Path, grids: str, quiet: bool, profile_out: Path | None, bench_out: Path | None) -> None:
    """Tables I-II of the paper: landing errors of 13041 synthesized test throws per condition.

    Every method x fit (pos, pos+vel) x frame (world, goal_facing) x training grid; writes
    tables.json, tables.md (the paper's numbers beside ours) and figures (Fig. 2, Fig. 3).
    """
    from pipeline import benchmark as stage

    try:
        spacings = tuple(float(g) for g in grids.split(","))
    except ValueError:
        raise click.BadParameter(f"'{grids}' is not a comma-separated list of spacings") from None

    rows = stage.ude2007(out, grids=spacings, progress=_progress(quiet), bench_json=bench_out, profile_txt=profile_out)
    for written in (profile_out, bench_out):
        if written is not None:
            click.echo(f"wrote {written}")
    for r in rows:
        if r["default"]:
            click.echo(
                f"{r['space']}, grid {r['grid_m']:g} m, default ({r['method']}, {r['fit']}, {r['frame']}): mean "
                f"{r['mean_full_cm']:.2f}/{r['mean_reduced_cm']:.2f} cm, max "
                f"{r['max_full_cm']:.2f}/{r['max_reduced_cm']:.2f} cm (full/reduced)"
            )
    click.echo(f"wrote {out / 'tables.md'}")


@benchmark.command("flight")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/flight"), show_default=True)
@click.option("--rates", default="100,120,240", show_default=True, help="Recording rates, Hz.")
@click.option("--seed", type=int, default=7, show_default=True)
@click.option("--quiet", is_flag=True, help="No progress bar.")
def bench_flight(out: Path, rates: str, seed: int, quiet: bool) -> None:
    """Real balls: recorded sets of a tennis ball (drag) and of a drag-free ball at each rate, end to end
    with default options, judged by the flight each ball was recorded with; beside them --aim none and
    the flight computed drag-free (segment --drag 0). Writes flight.json and flight.md."""
    from pipeline import benchmark as stage

    try:
        hz = tuple(float(r) for r in rates.split(","))
    except ValueError:
        raise click.BadParameter(f"'{rates}' is not a comma-separated list of rates in Hz") from None
    for r in stage.flight_accuracy(out, hz, seed=seed, progress=_progress(quiet)):
        d = r["default"]
        click.echo(
            f"{r['ball']}, {r['rate_hz']:g} Hz: drag {r['flight']['describe']}; lands {d['mean_cm']:.2f} cm from its "
            f"goals on average (max {d['max_cm']:.2f}); --aim none {r['aim_none']['mean_cm']:.2f}, drag-free flight "
            f"{r['drag_free']['mean_cm']:.2f}"
        )
    click.echo(f"wrote {out / 'flight.md'}")


@benchmark.command("next")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/next"), show_default=True)
@click.option("--grid", type=_Number(0.25, 4.0), default=1.0, show_default=True, help="Spacing of the first throws, m.")
@click.option("--new", "n_new", type=_Number(1, 50, integer=True), default=5, show_default=True,
              help="Throws added.")  # fmt: skip
@click.option("--draws", type=_Number(1, 1000, integer=True), default=20, show_default=True,
              help="Random placements averaged.")  # fmt: skip
@click.option("--quiet", is_flag=True, help="No progress bar.")
def bench_next(out: Path, grid: float, n_new: int, draws: int, quiet: bool) -> None:
    """Where to demonstrate next: designed throws on a grid plus N more, placed as `report` proposes, at
    random (the mean of --draws) or as a regular refinement; the landing error over the area of each.
    Writes next.json and next.md."""
    from pipeline import benchmark as stage

    d = stage.next_demonstrations(out, grid, n_new, draws, progress=_progress(quiet))
    for key in ("before", "proposed", "random", "regular"):
        click.echo(f"{key}: landing error mean {d[key]['mean_cm']:.3f} cm, max {d[key]['max_cm']:.3f} cm")
    click.echo(f"wrote {out / 'next.md'}")


def _echo_entries(entries: list[dict[str, Any]], out: Path, extra: list[str] | None = None) -> None:
    """A line per benchmark entry against its baseline, then ``extra`` lines and where they were written."""
    from pipeline.benchmark import describe_entry

    for e in entries:
        click.echo(describe_entry(e))
    for line in extra or []:
        click.echo(line)
    click.echo(f"wrote {out}")


@benchmark.command("speed")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/bench.json"), show_default=True)
def bench_speed(out: Path) -> None:
    """Batched synthesis per goal against the naive per-goal sparse solve (same run, same library)."""
    from pipeline import benchmark as stage

    _echo_entries(stage.speed(out), out)


@benchmark.command("output")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/bench.json"), show_default=True)
def bench_output(out: Path) -> None:
    """`pipeline synthesize` for many goals (MCAP files, a table) against one process per goal (same run)."""
    from pipeline import benchmark as stage

    _echo_entries(stage.batch_output(out), out)


@benchmark.command("start")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/bench.json"), show_default=True)
def bench_start(out: Path) -> None:
    """`pipeline synthesize --goal` against `python -c "import numpy"`, and the first run after an install
    against the second (same run)."""
    from pipeline import benchmark as stage

    _echo_entries(stage.start_speed(out), out)


@benchmark.command("loo")
@click.option("--demos", type=click.Path(path_type=Path), help="Recorded demonstrations to time too.")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/bench.json"), show_default=True)
def bench_loo(demos: Path | None, out: Path) -> None:
    """Leave-one-out (shared knot search) against refitting every fold from scratch: 45 and 561 designed
    throws, and --demos (same run, the same rows)."""
    from pipeline import benchmark as stage

    _echo_entries(stage.loo_speed(out, demos), out)


@benchmark.command("build")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/bench.json"), show_default=True)
def bench_build(out: Path) -> None:
    """`pipeline build` time and peak memory at 561 and 5151 designed examples (same run)."""
    from pipeline import benchmark as stage

    entries = stage.build_scale(out)
    runs = [
        f"  {r['examples']} examples: {r['wall_s']:.1f} s, peak {r['peak_mb']:.0f} MB"
        for r in entries[0]["detail"]["runs"]
    ]
    _echo_entries(entries, out, runs)


@benchmark.command("scale")
@click.option(
    "--grid",
    type=_Number(0.03, 1.0),
    default=0.125,
    show_default=True,
    help="Basket grid of the archive, m (0.125: 561 recordings of one throw; it must divide the 4 x 2 m area).",
)
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/bench.json"), show_default=True)
def bench_scale(grid: float, out: Path) -> None:
    """Ingest an archive written by `simulate --as-recording`: local (1 process, default), Ray (1, 2 workers)."""
    from pipeline import benchmark as stage

    entries = stage.scale_speed(out, grid)
    detail = entries[0]["detail"]
    runs = [f"  {name}: {r['files_per_s']:.1f} files/s ({r['wall_s']:.1f} s, {r['workers']} worker(s), "
            f"efficiency {r['efficiency']:.2f})" for name, r in detail["runs"].items()]  # fmt: skip
    same = "the same bytes" if detail["outputs_identical"] else "NOT the same bytes"
    _echo_entries(entries, out, [*runs, f"  {detail['recordings']} recordings; the folders are {same}"])


@benchmark.command("ingest")
@click.argument("files", nargs=-1, type=click.Path(path_type=Path))
@click.option("--map", "map_path", type=click.Path(path_type=Path), default=Path("recordings/sim/topic_map.toml"))
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/bench.json"), show_default=True)
def bench_ingest(files: tuple[Path, ...], map_path: Path, out: Path) -> None:
    """Ingest throughput against rosbags AnyReader deserialization of the same files (same run)."""
    from pipeline import benchmark as stage

    paths = list(files) or [Path("recordings/sim/session_00.mcap"), Path("recordings/sim/session_00.bag")]
    for e in stage.ingest_speed(out, paths, map_path):
        d = e["detail"]
        click.echo(
            f"{e['name']}: {d['msgs_per_s']:.0f} msg/s vs {d['baseline_msgs_per_s']:.0f} msg/s AnyReader "
            f"-> {e['ratio']:.2f}x ({d['messages']} messages)"
        )
    click.echo(f"wrote {out}")


@benchmark.command("ik")
@click.option("--out", type=click.Path(path_type=Path), default=Path("reports/bench.json"), show_default=True)
@click.option(
    "--grid", type=_Number(0.05, 10.0), default=0.25, show_default=True, help="Training grid of the designed throws, m."
)
def bench_ik(out: Path, grid: float) -> None:
    """Retargeting (warm-started IK along trajectories) against cold-started per-sample IK (same run)."""
    from pipeline import benchmark as stage

    for e in stage.ik_speed(out, grid):
        d = e["detail"]
        click.echo(
            f"{e['name']}: {d['samples_per_s']:.0f} samples/s ({d['samples']} samples, worst residual "
            f"{d['worst_residual_m'] * 1000:.4f} mm) vs cold start {1 / e['baseline_value']:.0f} samples/s "
            f"-> {e['ratio']:.1f}x; Pinocchio per step {d['pinocchio_per_step_samples_per_s']:.0f} samples/s"
        )
    click.echo(f"wrote {out}")


def main() -> None:
    try:
        cli(prog_name="pipeline")
    finally:
        # everything the run made lives until the process ends: spare the final collection a walk over
        # it (0.3-0.5 s after a synthesis, most of it numba's compiled-code objects; measured)
        gc.freeze()


if __name__ == "__main__":
    main()
