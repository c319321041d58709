"""``pipeline report``: one self-contained HTML page (figures as PNG files beside it) and a Markdown
summary for one demonstration set or library, or several side by side.

Per set: where it came from (recordings, throws found and rejected with the reasons, release
detection, rates, gaps), the examples' velocity profiles with the common knots (Fig. 2), the timing
function over the goal area with the examples' own durations and release times (Figs. 4/7), the fit
residual per example, IK residuals and joint-limit use when retargeted, the coverage of the goal
area, and leave-one-out cross-validation for every method; with ``--benchmark``, the Tables I-II
figures and the error heat map (Fig. 3) of ``pipeline benchmark ude2007``.
"""

from __future__ import annotations

import html
import json
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from pipeline.core.fit import state_at
from pipeline.core.regression import METHODS, goal_groups, tricube
from pipeline.core.uncertainty import fit_landing_uncertainty, fold_scales
from pipeline.domain import evaluation as evaluate
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.library import BuildOptions, Library
from pipeline.domain.paper import CELLS, PAPER_CM
from pipeline.domain.proposals import next_goals
from pipeline.domain.replay_folds import folds_of
from pipeline.domain.synthesis import landing_uncertainty, timing_values
from pipeline.errors import PipelineError
from pipeline.io import plots
from pipeline.io.artifacts import ArtifactError, detect
from pipeline.io.atomic import check_output
from pipeline.io.evaluation_mcap import FOLD_GAP_S, Fold, write_evaluation
from pipeline.io.executor import Executor, executor_of
from pipeline.io.rerun_log import Scene, Throw, write_scene
from pipeline.io.tables import DatasetError, make_table, read_dataset, write_atomic_dir, write_parquet
from pipeline.progress import Progress, no_progress
from pipeline.schema import load_schema, validate_table

LOO_MODES = ("auto", "refit", "shared", "off")


class ReportError(PipelineError, ValueError):
    """Inputs a report cannot be made of."""


@dataclass(frozen=True)
class ReportOptions:
    """Attributes:
    loo: leave-one-out: ``refit`` (rebuild every fold from the demonstrations), ``shared`` (the
        library's knots and fits without the example), ``auto`` (refit when the demonstrations are
        at hand) or ``off``.
    build: how a library is built from a demonstrations input (a library input keeps its own).
    benchmark: folder of ``pipeline benchmark ude2007`` output to include.
    """

    loo: str = "auto"
    build: BuildOptions = field(default_factory=BuildOptions)
    benchmark: Path | None = None
    methods: tuple[str, ...] = METHODS
    propose: int = 5
    """Goals to propose for the next demonstrations (0: none)."""


@dataclass
class SetReport:
    name: str
    path: Path
    kind: str
    library: Library
    demos: Demonstrations | None
    segmentation: dict[str, pa.Table] | None
    retargeting: dict[str, pa.Table] | None
    loo_mode: str = "off"
    loo: list[evaluate.LooRow] = field(default_factory=list)
    coverage: evaluate.Coverage | None = None
    figures: dict[str, str] = field(default_factory=dict)
    proposals: NDArray[np.float64] | None = None
    """The goals to demonstrate next (k, 2), m, where the set is a throw with 2-D goals."""

    def headline(self) -> str:
        """One line: the set and its leave-one-out result for the default method."""
        line = f"{self.name}: {len(self.library.ids)} examples"
        summary = {r["method"]: r for r in evaluate.loo_summary(self.loo)}
        d = summary.get(self.library.manifest.default_method)
        if d is None:
            return line
        if d["examples"] == d["refused"]:
            return line + (
                f", leave-one-out ({self.loo_mode}) {d['method']}: every held-out example lies outside the others' "
                "support (too few examples to cross-validate)"
            )
        if self.is_throw:
            return line + (
                f", leave-one-out ({self.loo_mode}) {d['method']}: landing error mean "
                f"{d['landing_mean_m'] * 100:.2f} cm, max {d['landing_max_m'] * 100:.2f} cm"
            )
        return (
            line + f", leave-one-out ({self.loo_mode}) {d['method']}: hand path RMS {d['hand_rms_mean_m'] * 100:.2f} cm"
        )

    @property
    def is_throw(self) -> bool:
        return self.library.is_throw


def _optional(path: Path, schema: str) -> dict[str, pa.Table] | None:
    files = [path / t["file"] for t in load_schema(schema)["tables"].values() if not t.get("optional")]
    return read_dataset(path, schema) if all(f.is_file() for f in files) else None


def _is_beside(source: Path, library: Path) -> bool:
    """Whether ``source`` lies inside the library folder's parent (where build wrote its relative source)."""
    parent = Path(library).resolve().parent
    target = Path(source).resolve()
    return target != parent and parent in target.parents


def load_set(path: Path, options: ReportOptions) -> SetReport:
    """A demonstrations or library folder, with the demonstrations and stage tables found beside it."""
    path = Path(path)
    try:
        kind = detect(path)
    except ArtifactError as exc:
        raise ReportError(f"{path}: not a demonstrations or library folder ({str(exc).split(': ', 1)[-1]})") from None
    if kind == "library":
        library = Library.load(path)
        demos_path = library.manifest.provenance.source
        demos = None
        # only a source beside the library (in its parent folder): an edited manifest points nowhere else
        if demos_path is not None and not _is_beside(demos_path, path):
            demos_path = None
        if demos_path is not None and (demos_path / "samples.parquet").is_file():
            try:
                demos = Demonstrations.read(demos_path)
            except DatasetError:
                demos = None
            if demos is not None and tuple(demos.ids) != tuple(library.ids):
                demos = None
        where = demos_path if demos is not None else None
    elif kind == "demonstrations":
        demos = Demonstrations.read(path)
        library = Library.build(demos, options.build, source=path)
        where = path
    else:
        raise ReportError(f"{path}: not a demonstrations or library folder")
    seg = _optional(where, "segmentation") if where is not None else None
    ik = _optional(where, "retargeting") if where is not None else None
    return SetReport(path.name or str(path), path, kind, library, demos, seg, ik)


def _hand_view(rep: SetReport) -> Demonstrations:
    """The examples as hand paths in world (Cartesian: as recorded or as fitted; joint space: FK)."""
    lib, demos = rep.library, rep.demos
    n = len(lib.ids)
    times, pos, vel = [], [], []
    for i in range(n):
        if demos is not None and demos.velocities is not None:
            t, p, v = demos.times[i], demos.positions[i], demos.velocities[i]
        else:
            t, p, v = lib.example_fit(i)
        p, v = lib.manifest.space.hand(p, v)
        times.append(t)
        pos.append(p)
        vel.append(v)
    base = None
    if lib.frame.kind == "goal_facing":
        base = lib.frame.pivot
    elif demos is not None:
        base = demos.base_xy
    return Demonstrations(
        ids=list(lib.ids),
        sources=list(lib.sources),
        goals=lib.goals,
        durations=lib.durations,
        release_times=lib.release_times,
        outcomes=["-"] * n,
        miss_distances=np.full(n, np.nan),
        times=times,
        positions=pos,
        velocities=vel,
        goal_names=list(lib.manifest.goal_names),
        goal_units=list(lib.manifest.goal_units),
        base_xy=base,
        flight=lib.manifest.flight,
    )


def _timing_grid(lib: Library, cov: evaluate.Coverage) -> dict[str, NDArray[np.float64]]:
    gx, gy = lib.frame.goal_xy
    xx, yy = np.meshgrid(cov.x, cov.y)
    q = np.zeros((xx.size, 2))
    q[:, gx], q[:, gy] = xx.ravel(), yy.ravel()
    reg = lib.regressor
    w = tricube(np.linalg.norm(q[:, None, :] - reg.goals[None], axis=2) / reg.scales[None])
    ok = cov.status.ravel() != 2
    dur = np.full(len(q), np.nan)
    rel = np.full(len(q), np.nan)
    d, r = timing_values(lib, q[ok], lib.manifest.default_method, w[ok])
    if r is not None:
        r = np.clip(r, 0.0, d)
    dur[ok] = d
    out = {"duration_s": dur.reshape(xx.shape)}
    if r is not None:
        rel[ok] = r
        out["release_time_s"] = rel.reshape(xx.shape)
    return out


def analyse(
    rep: SetReport, options: ReportOptions, progress: Progress = no_progress, executor: Executor | None = None
) -> None:
    """Leave-one-out (the refit folds that leave the shared knot search on ``executor``, if given) and
    coverage for one set (fills ``rep``)."""
    mode = options.loo
    if mode not in LOO_MODES:
        raise ReportError(f"unknown leave-one-out mode '{mode}'; choose one of {', '.join(LOO_MODES)}")
    if mode == "auto":
        mode = "refit" if rep.demos is not None else "shared"
    if mode == "refit" and rep.demos is None:
        raise ReportError(f"{rep.path}: leave-one-out refit needs the library's demonstrations; use --loo shared")
    rep.loo_mode = mode
    if mode != "off":
        opts = options.build if rep.kind == "demonstrations" else BuildOptions.of(rep.library.manifest)
        rep.loo = evaluate.leave_one_out(
            rep.library, rep.demos if mode == "refit" else None, opts, options.methods, progress,
            keep=rep.library.manifest.default_method, executor=executor,
        )  # fmt: skip
    if rep.library.goals.shape[1] == 2:
        rep.coverage = evaluate.coverage(rep.library)
        if options.propose and landing_uncertainty(rep.library) is not None:
            default = [r for r in rep.loo if r.method == rep.library.manifest.default_method]
            by_id = {r.example_id: r.landing_error_m for r in default}
            errors = np.array([by_id.get(i, np.nan) for i in rep.library.ids]) if default else None
            rep.proposals = next_goals(rep.library, options.propose, errors)


def draw(rep: SetReport, out: Path, prefix: str) -> None:
    """Every figure of one set into ``out`` (names recorded in ``rep.figures``)."""
    lib = rep.library

    def name(key: str) -> str:
        rep.figures[key] = f"{prefix}_{key}.png"
        return str(out / rep.figures[key])

    hand = _hand_view(rep)
    gx, gy = lib.frame.goal_xy
    plots.velocity_profiles(hand.times, hand.velocities or [], hand.durations, hand.goals[:, [gx, gy]],
                            hand.base_xy, Path(name("velocity")), lib.knots)  # fmt: skip
    if rep.coverage is not None:
        cov = rep.coverage
        grid = _timing_grid(lib, cov)
        own = {"duration_s": lib.durations}
        if "release_time_s" in grid:
            own["release_time_s"] = lib.release_times
        plots.timing_maps(cov.x, cov.y, grid, lib.goals, own, Path(name("timing")))
        radius = None
        u = landing_uncertainty(lib)
        if u is not None:
            xx, yy = np.meshgrid(cov.x, cov.y)
            radius = u.radius(lib.goals, np.column_stack([xx.ravel(), yy.ravel()])).reshape(xx.shape)
            radius[cov.status >= 2] = np.nan  # refused there: no landing to be sure of
        plots.coverage_map(cov.x, cov.y, cov.status, cov.support, lib.goals, Path(name("coverage")), radius,
                           rep.proposals)  # fmt: skip
    unit, scale = ("mrad", 1e3) if lib.manifest.space.is_joint else ("mm", 1e3)
    plots.per_example_bars(
        list(lib.ids),
        {"RMS": lib.fit_rms * scale, "max": lib.fit_max * scale},
        f"fit residual ({unit})",
        "Spline fit residual per example (common knots)",
        Path(name("fit")),
    )
    if rep.retargeting is not None:
        ex = rep.retargeting["examples"].to_pydict()
        plots.per_example_bars(
            ex["example_id"],
            {"worst IK residual": np.array(ex["max_residual_m"]) * 1e6},
            "residual (um)",
            "Worst IK residual per example",
            Path(name("ik")),
        )
        ratios = np.array(ex["peak_speed_rad_s"]) / np.array(ex["speed_limit_rad_s"])
        joints = [f"joint {k + 1}" for k in range(ratios.shape[1])]
        plots.limit_use_map(ex["example_id"], ratios, joints, "Peak joint speed / limit", Path(name("limits")))
    elif rep.library.manifest.space.is_joint:  # a robot's own log or designed robot throws: no IK report
        uses = rep.library.limit_use()
        ratios = np.array([u.peak_speed / u.speed_limit for u in uses])
        joints = [f"joint {k + 1}" for k in range(ratios.shape[1])]
        plots.limit_use_map(list(rep.library.ids), ratios, joints, "Peak joint speed / limit", Path(name("limits")))
    if rep.loo:
        goals = np.array([r.goal for r in rep.loo if r.method == rep.loo[0].method])
        metric = "landing_error_m" if rep.is_throw else "hand_rms_m"
        label = "landing error (cm)" if rep.is_throw else "hand RMS difference (cm)"
        vals = {
            m: np.array([getattr(r, metric) for r in rep.loo if r.method == m]) * 100
            for m in dict.fromkeys(r.method for r in rep.loo)
        }
        plots.goal_scatter(
            goals[:, list(lib.frame.goal_xy)],
            vals,
            label,
            f"Leave-one-out ({rep.loo_mode}): each example predicted from the others ({label})",
            Path(name("loo")),
        )


# ---------------------------------------------------------------------------------------------- text


def _fmt(v: Any, digits: int = 2) -> str:
    if isinstance(v, float):
        return "-" if not np.isfinite(v) else f"{v:.{digits}f}"
    return str(v)


def overview(rep: SetReport) -> list[tuple[str, str]]:
    """``(label, value)`` rows summarizing one set."""
    lib, m = rep.library, rep.library.manifest
    unit = "mrad" if m.space.is_joint else "mm"
    g = lib.goals
    rows = [
        ("input", f"{rep.kind} {rep.path}"),
        ("examples", str(len(lib.ids))),
        ("space / frame", f"{m.space.kind} / {lib.frame.kind}"),
        (
            "fit rows / kernel neighbours / timing / aim",
            f"{m.fit.rows} / {m.fit.kernel_neighbors} / {m.timing.mode} / {m.timing.aim}",
        ),
        ("common interior knots", str(len(lib.knots) - 12)),
        ("sample rate (Hz)", f"{m.sample_rate_hz:.1f}"),
        (
            "goal range (m)",
            f"x {g[:, 0].min():.2f}..{g[:, 0].max():.2f}, y {g[:, 1].min():.2f}..{g[:, 1].max():.2f}"
            if g.shape[1] >= 2
            else "-",
        ),
        ("duration (s)", f"{lib.durations.min():.3f}..{lib.durations.max():.3f}"),
        (
            "fit residual RMS, worst max",
            f"{lib.fit_rms.mean() * 1e3:.3f}, {lib.fit_max.max() * 1e3:.3f} {unit}",
        ),
    ]
    if rep.segmentation is not None:
        recs = rep.segmentation["recordings"].to_pydict()
        th = rep.segmentation["throws"].to_pydict()
        methods: dict[str, int] = {}
        for k in th["release_method"]:
            methods[k] = methods.get(k, 0) + 1
        rates = sorted({round(r, 1) for r in recs["hand_rate_hz"]})
        rows += [
            ("recordings", str(len(recs["recording_id"]))),
            ("throws found / candidates rejected", f"{sum(recs['throws'])} / {sum(recs['rejected'])}"),
            ("release detection", ", ".join(f"{k} {v}" for k, v in sorted(methods.items()))),
            ("outcomes", ", ".join(f"{k} {th['outcome'].count(k)}" for k in sorted(set(th["outcome"])))),
            ("hand rate (Hz)", ", ".join(f"{r:g}" for r in rates)),
            ("occlusion gaps bridged", str(rep.segmentation["gaps"].num_rows)),
            ("messages read / used", f"{sum(recs['messages_read'])} / {sum(recs['messages_used'])}"),
        ]
    if rep.retargeting is not None:
        ex = rep.retargeting["examples"].to_pydict()
        rows += [
            ("worst IK residual (mm)", f"{max(ex['max_residual_m']) * 1e3:.4f}"),
            (
                "examples exceeding a joint limit",
                f"{sum(bool(x) for x in ex['limits_exceeded'])} of {len(ex['example_id'])}",
            ),
            ("examples rejected by retargeting", str(rep.retargeting["rejected"].num_rows)),
        ]
    if rep.coverage is not None:
        f = rep.coverage.fractions()
        rows.append(
            (
                "coverage of the mapped area",
                f"interpolated {f['interpolated']:.0%}, "
                f"extrapolated {f['extrapolated']:.0%}, refused {f['refused']:.0%}",
            )
        )
    if rep.loo:
        s = {r["method"]: r for r in evaluate.loo_summary(rep.loo)}
        d = s.get(m.default_method) or next(iter(s.values()))
        key = "landing" if rep.is_throw else "hand RMS"
        val = (
            f"mean {_fmt(d['landing_mean_m'] * 100)}, max {_fmt(d['landing_max_m'] * 100)} cm"
            if rep.is_throw
            else f"mean {_fmt(d['hand_rms_mean_m'] * 100)} cm"
        )
        rows.append((f"leave-one-out {key}, {d['method']} ({rep.loo_mode})", val))
    return rows


LOO_COLUMNS = (
    ("method", "method", None),
    ("examples", "examples", None),
    ("refused", "refused", None),
    ("landing_mean_m", "landing mean (cm)", 100.0),
    ("landing_median_m", "landing median (cm)", 100.0),
    ("landing_max_m", "landing max (cm)", 100.0),
    ("hand_rms_mean_m", "hand path RMS (cm)", 100.0),
    ("duration_error_mean_s", "mean abs. duration error (ms)", 1000.0),
)
"""Key of :func:`loo_summary` (SI), header, and the factor to the header's unit."""


def _benchmark_rows(bench: Path) -> list[dict[str, Any]]:
    try:
        return list(json.loads((bench / "tables.json").read_text()))
    except (OSError, json.JSONDecodeError) as exc:
        raise ReportError(f"{bench / 'tables.json'}: cannot read the benchmark tables ({exc})") from exc


def _table_html(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _table_md(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join(c.replace("|", "/") for c in r) + " |" for r in rows
    ]


SECTIONS = (
    ("velocity", "Velocity profiles with the common knots (Fig. 2)"),
    ("timing", "Timing function over the goal area (Figs. 4 and 7)"),
    ("fit", "Fit residual per example"),
    ("ik", "IK residuals"),
    ("limits", "Joint-speed limit use"),
    ("coverage", "Coverage: where synthesis is supported"),
    ("loo", "Leave-one-out cross-validation"),
)

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2rem auto;max-width:1400px;
padding:0 1rem;color:#222}
h1{font-size:1.6rem}h2{font-size:1.25rem;margin-top:2.2rem;border-bottom:1px solid #ddd}h3{font-size:1rem}
table{border-collapse:collapse;margin:.6rem 0;font-size:.85rem}td,th{border:1px solid #ccc;padding:.25rem .5rem;
text-align:left;vertical-align:top}th{background:#f3f3f3}.sets{display:flex;flex-wrap:wrap;gap:1.2rem}
.sets figure{margin:0;flex:1 1 520px}figure img{max-width:100%;border:1px solid #eee}figcaption{font-size:.8rem;
color:#555}.status{font-size:.8rem;color:#555}details{margin:.4rem 0}
"""

SCRIPT = """
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var ok = imgs.filter(function (i) { return i.complete && i.naturalWidth > 0; });
  var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); });
  document.body.setAttribute('data-figures-total', imgs.length);
  document.body.setAttribute('data-figures-loaded', ok.length);
  document.body.setAttribute('data-figures-broken', bad.map(function (i) { return i.getAttribute('src'); }).join(' '));
  document.getElementById('status').textContent = ok.length + ' of ' + imgs.length + ' figures loaded';
});
"""


def repeat_spread(rep: SetReport) -> list[list[str]]:
    """Per target thrown at more than once: examples, and the spread (standard deviation) of their
    durations, release times and landings (each example's release state flown by the library's flight model). That
    spread is the demonstrator's own repeatability, the floor of any accuracy."""
    lib = rep.library
    group = goal_groups(lib.goals)
    hand = _hand_view(rep)
    height = lib.manifest.goal_height
    rows = []
    for g in range(int(group.max()) + 1):
        idx = np.nonzero(group == g)[0]
        if idx.size < 2:
            continue
        land = "-"
        if height is not None and np.all(np.isfinite(lib.release_times[idx])):
            pts = []
            for i in idx:
                p, v = state_at(hand.times[i], hand.positions[i], hand.velocities[i], lib.release_times[i])  # type: ignore[index]
                pts.append(lib.flight.landing_point(p, v, height)[0])
            arr = np.array(pts)
            land = f"{np.sqrt(np.mean(np.sum((arr - arr.mean(axis=0)) ** 2, axis=1))) * 100:.1f}"
        q = lib.goals[idx].mean(axis=0)
        rows.append([", ".join(f"{v:.2f}" for v in q), str(idx.size), f"{np.std(lib.durations[idx]) * 1000:.1f}",
                     f"{np.nanstd(lib.release_times[idx]) * 1000:.1f}", land])  # fmt: skip
    return rows


def calibration_rows(s: SetReport) -> list[list[str]]:
    """How well the stated 90 % landing radius holds on the set's held-out throws: the library's model
    (learned at build from its own leave-one-out) on this report's folds, and a model learned from this
    report's folds, each fold's radius without it (nested leave-one-out). Empty where there is none."""
    lib, u = s.library, landing_uncertainty(s.library)
    rows = [r for r in s.loo if r.method == lib.manifest.default_method]
    if u is None or not rows or not s.is_throw:
        return []
    goals = np.array([r.goal for r in rows])
    err = np.array([r.landing_error_m for r in rows])
    ok = np.isfinite(err)
    scale = fold_scales(goals)
    held = float(np.mean(err[ok] <= u.ratio * scale[ok])) if ok.any() else np.nan
    out = [["the library's radius model (its own leave-one-out at build)", str(int(ok.sum())), f"{held:.0%}",
            f"{np.mean(u.ratio * scale[ok]) * 100:.2f}"]]  # fmt: skip
    own = fit_landing_uncertainty(goals, err)
    if own is not None:
        out.append([f"learned from these {s.loo_mode} folds, each held out in turn (nested)", str(own.n_folds),
                    f"{own.coverage:.0%}", f"{np.mean(own.ratio * scale[ok]) * 100:.2f}"])  # fmt: skip
    return out


CALIBRATION_HEADER = ["radius model", "held-out throws", "within their 90 % radius", "mean radius (cm)"]


def _uncertainty_sections(s: SetReport) -> tuple[list[str], list[str]]:
    """HTML and Markdown of how sure synthesis is (the calibration table) and the goals to demonstrate next."""
    h: list[str] = []
    md: list[str] = []
    rows = calibration_rows(s)
    if rows:
        title = f"How sure: the 90 % landing radius of {s.name}"
        note = ("Each synthesized goal carries a radius its landing falls within with 90 % probability, learned from "
                "leave-one-out residuals as a function of the goal's distance to the nearest examples and how far it "
                "extrapolates (Batch.table() column landing_radius_90_m, the MCAP metadata, the coverage map's dashed "
                "contours). Calibrated if the held-out throws fall within it about 90 % of the time.")  # fmt: skip
        h += [f"<h2>{html.escape(title)}</h2>", f"<p>{html.escape(note)}</p>", _table_html(CALIBRATION_HEADER, rows)]
        md += [f"## {title}", "", note, "", *_table_md(CALIBRATION_HEADER, rows), ""]
    if s.proposals is not None and len(s.proposals):
        u = landing_uncertainty(s.library)
        radius = u.radius(s.library.goals, _full_goals(s.library, s.proposals)) if u is not None else None
        prow = [[str(k + 1), f"{p[0]:.2f}", f"{p[1]:.2f}", f"{radius[k] * 100:.2f}" if radius is not None else ""]
                for k, p in enumerate(s.proposals)]  # fmt: skip
        title = f"Where to demonstrate next in {s.name}"
        note = (f"The {len(prow)} goals that most lower the predicted landing error over the examples' goal area, in "
                f"order (stars on the coverage map; {NEXT_GOALS} holds them for the thrower, and `pipeline synthesize "
                "--goals` reads it).")  # fmt: skip
        hdr = ["order", "goal x (m)", "goal y (m)", "radius now (cm)"]
        h += [f"<h2>{html.escape(title)}</h2>", f"<p>{html.escape(note)}</p>", _table_html(hdr, prow)]
        md += [f"## {title}", "", note, "", *_table_md(hdr, prow), ""]
    return h, md


NEXT_GOALS = "next_goals.csv"


def _full_goals(lib: Library, xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Goals in the library's dimensions from ``(k, 2)`` points on its goal plane (2-D goals)."""
    out = np.zeros((len(xy), lib.goals.shape[1]))
    gx, gy = lib.frame.goal_xy
    out[:, gx], out[:, gy] = xy[:, 0], xy[:, 1]
    return out


def next_goals_csv(sets: list[SetReport]) -> str | None:
    """The proposed goals of every set, in order, as a goals file ``pipeline synthesize --goals`` reads
    (a header of the goal names; each set's goals after a ``#`` line naming it), or None."""
    lines: list[str] = []
    for s in sets:
        if s.proposals is None:
            continue
        if not lines:
            lines.append(",".join(s.library.manifest.goal_names))
        lines.append(f"# {s.name}: the goals to demonstrate next, most useful first")
        lines += [",".join(f"{v:.3f}" for v in g) for g in _full_goals(s.library, s.proposals)]
    return "\n".join(lines) + "\n" if lines else None


def _set_sections(s: SetReport) -> tuple[list[str], list[str]]:
    """HTML and Markdown of one set's recordings, rejected candidates, repeated targets and joint limits."""
    h, md = _uncertainty_sections(s)
    repeats = repeat_spread(s)
    if repeats:
        hdr = ["goal (m)", "examples", "duration spread (ms)", "release-time spread (ms)", "landing spread (cm)"]
        title = f"Repeated targets in {s.name}: the demonstrator's own repeatability"
        h += [f"<h2>{html.escape(title)}</h2>", _table_html(hdr, repeats)]
        md += [f"## {title}", "", *_table_md(hdr, repeats), ""]
    if s.segmentation is not None:
        recs = s.segmentation["recordings"].to_pydict()
        rrows = [
            [
                recs["recording_id"][k],
                recs["source"][k],
                f"{recs['duration_s'][k]:.1f}",
                f"{recs['hand_rate_hz'][k]:.1f}",
                str(recs["throws"][k]),
                str(recs["rejected"][k]),
            ]
            for k in range(len(recs["recording_id"]))
        ]
        hdr = ["recording", "file", "duration (s)", "hand rate (Hz)", "throws", "rejected"]
        h += [f"<h2>Recordings of {html.escape(s.name)}</h2>", _table_html(hdr, rrows)]
        md += [f"## Recordings of {s.name}", "", *_table_md(hdr, rrows), ""]
        rej = s.segmentation["rejected"].to_pydict()
        reasons: dict[str, list[str]] = {}
        for r in rej["reason"]:  # grouped by the reason with its numbers taken out
            reasons.setdefault(re.sub(r"-?\d+(\.\d+)?", "#", r), []).append(r)
        rrows = [[k, str(len(v)), v[0]] for k, v in sorted(reasons.items(), key=lambda kv: -len(kv[1]))]
        hdr = ["reason", "count", "for example"]
        h += ["<h3>Candidates rejected, by reason</h3>", _table_html(hdr, rrows)]
        detail = [
            [rej["recording_id"][k], f"{rej['start_s'][k]:.2f}", f"{rej['end_s'][k]:.2f}", rej["reason"][k]]
            for k in range(len(rej["reason"]))
        ]
        h.append(
            "<details><summary>every rejected candidate</summary>"
            + _table_html(["recording", "start (s)", "end (s)", "reason"], detail)
            + "</details>"
        )
        md += ["### Candidates rejected, by reason", "", *_table_md(hdr, rrows), ""]
    if s.retargeting is not None:
        ex = s.retargeting["examples"].to_pydict()
        lines = [(e, x) for e, xs in zip(ex["example_id"], ex["limits_exceeded"], strict=True) for x in xs]
        h.append(f"<h2>Joint limits exceeded in {html.escape(s.name)}</h2>")
        h.append(f"<p>{len(lines)} limit(s) exceeded over {len(ex['example_id'])} examples.</p>")
        h.append(
            "<details><summary>every limit exceeded</summary>"
            + _table_html(["example", "limit"], [list(x) for x in lines])
            + "</details>"
        )
        rej = s.retargeting["rejected"].to_pydict()
        if rej["example_id"]:
            h.append(
                _table_html(
                    ["rejected example", "reason"],
                    [list(x) for x in zip(rej["example_id"], rej["reason"], strict=True)],
                )
            )
    return h, md


def _loo_sections(have: list[SetReport]) -> tuple[list[str], list[str]]:
    """HTML and Markdown of the leave-one-out tables of every set."""
    h: list[str] = []
    md: list[str] = []
    for s in have:
        summ = evaluate.loo_summary(s.loo)
        hdr = [c[1] for c in LOO_COLUMNS]
        rows = [[_fmt(r[k] * f if f is not None else r[k]) for k, _, f in LOO_COLUMNS] for r in summ]
        note = (
            "every fold rebuilt from the other examples (knots, fits, kernel radii, timing)"
            if s.loo_mode == "refit"
            else "the library's knots and fits without the example"
        )
        h += [f"<h3>{html.escape(s.name)}: {note}</h3>", _table_html(hdr, rows)]
        md += [f"### {s.name}: {note}", "", *_table_md(hdr, rows), ""]
        detail = [
            [
                r.example_id,
                r.method,
                _fmt(r.landing_error_m * 100),
                _fmt(r.hand_rms_m * 100),
                _fmt(r.duration_error_s * 1000, 1),
                _fmt(r.release_error_s * 1000, 1),
                r.refused,
            ]
            for r in s.loo
        ]
        h.append(
            "<details><summary>per example</summary>"
            + _table_html(
                [
                    "example",
                    "method",
                    "landing (cm)",
                    "hand RMS (cm)",
                    "duration error (ms)",
                    "release error (ms)",
                    "refused",
                ],
                detail,
            )
            + "</details>"
        )
    return h, md


def _benchmark_section(bench: Path) -> tuple[list[str], list[str]]:
    """HTML and Markdown of the `benchmark ude2007` tables beside the paper's."""
    h: list[str] = []
    md: list[str] = []
    brows = _benchmark_rows(bench)
    hdr = [
        "space",
        "fit",
        "grid (m)",
        "method",
        "frame",
        "mean full",
        "mean reduced",
        "max full",
        "max reduced",
        "paper (mean full / reduced / max full / reduced)",
    ]
    rows = []
    for r in brows:
        if r["method"] not in ("linear", "constant") or (r["method"] == "constant") != (r["frame"] == "world"):
            continue
        paper = PAPER_CM[r["space"]][r["fit"]][r["grid_m"]]
        rows.append(
            [r["space"], r["fit"], f"{r['grid_m']:g}", r["method"], r["frame"]]
            + [f"{r[c]:.2f}" for c in CELLS]
            + [" / ".join(f"{paper[c]:.2f}" for c in CELLS)]
        )
    h += [
        "<h2>Benchmark: the paper's protocol (Tables I and II, cm)</h2>",
        "<p>Default (linear, goal-facing) and the paper's method (constant, world) beside the paper's numbers; "
        "every row is in tables.md.</p>",
        _table_html(hdr, rows),
    ]
    md += ["## Benchmark: the paper's protocol (Tables I and II, cm)", "", *_table_md(hdr, rows), ""]
    if (bench / "fig3_error_heatmap.png").is_file():
        h.append(
            "<figure><img src='benchmark_fig3_error_heatmap.png' alt='Fig. 3 error heat map'>"
            "<figcaption>Landing error over the basket area (Fig. 3)</figcaption></figure>"
        )
        md += ["![Fig. 3 error heat map](benchmark_fig3_error_heatmap.png)", ""]
    return h, md


def render(sets: list[SetReport], bench: Path | None, title: str) -> tuple[str, str]:
    """The HTML page and the Markdown summary."""
    names = [s.name for s in sets]
    h: list[str] = [
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
        f"<style>{CSS}</style><script>{SCRIPT}</script></head><body>",
        f"<h1>{html.escape(title)}</h1><p class='status' id='status'>figures loading</p>",
    ]
    md: list[str] = [f"# {title}", ""]
    # overview, one column per set
    labels = list(dict.fromkeys(lab for s in sets for lab, _ in overview(s)))
    per = [dict(overview(s)) for s in sets]
    rows = [[lab] + [p.get(lab, "-") for p in per] for lab in labels]
    h += ["<h2>Overview</h2>", _table_html(["", *names], rows)]
    md += ["## Overview", "", *_table_md(["", *names], rows), ""]
    for s in sets:
        hs, ms = _set_sections(s)
        h += hs
        md += ms
    for key, heading in SECTIONS:
        have = [s for s in sets if key in s.figures]
        if not have:
            continue
        h.append(f"<h2>{html.escape(heading)}</h2><div class='sets'>")
        md += [f"## {heading}", ""]
        for s in have:
            src = s.figures[key]
            h.append(
                f"<figure><img src='{src}' alt='{html.escape(heading)}: {html.escape(s.name)}'>"
                f"<figcaption>{html.escape(s.name)}</figcaption></figure>"
            )
            md += [f"![{heading}: {s.name}]({src})", ""]
        h.append("</div>")
        if key == "loo":
            hs, ms = _loo_sections(have)
            h += hs
            md += ms
    if bench is not None:
        hs, ms = _benchmark_section(bench)
        h += hs
        md += ms
    h.append("</body></html>")
    return "\n".join(h), "\n".join(md) + "\n"


def run(
    inputs: list[Path],
    out: Path,
    options: ReportOptions = ReportOptions(),
    progress: Progress = no_progress,
    force: bool = False,
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
) -> list[SetReport]:
    """Analyse every input and write ``index.html``, ``summary.md`` and the figures into ``out``; the
    leave-one-out folds that leave the shared knot search run one task each on ``executor`` (``local``:
    here unless ``workers`` > 1, or ``ray``); the same report."""
    if not inputs:
        raise ReportError("give at least one demonstrations or library folder")
    check_output(out, "report", [*inputs, *([options.benchmark] if options.benchmark else [])], force)
    sets = [load_set(p, options) for p in inputs]
    seen: dict[str, int] = {}
    for s in sets:  # distinct names for sets whose folders share a name
        seen[s.name] = seen.get(s.name, 0) + 1
        if seen[s.name] > 1:
            s.name = f"{s.name} ({seen[s.name]})"
    with executor_of(executor, workers, ray_address) as runner:
        for s in sets:
            analyse(s, options, progress, runner)
    if options.benchmark is not None and not (options.benchmark / "tables.json").is_file():
        raise ReportError(f"{options.benchmark}: no tables.json; run `pipeline benchmark ude2007 --out` first")

    def fill(tmp: Path) -> None:
        for k, s in enumerate(sets):
            draw(s, tmp, f"set{k + 1}")
        if options.benchmark is not None and (options.benchmark / "fig3_error_heatmap.png").is_file():
            shutil.copyfile(options.benchmark / "fig3_error_heatmap.png", tmp / "benchmark_fig3_error_heatmap.png")
        page, summary = render(sets, options.benchmark, f"Library report: {', '.join(s.name for s in sets)}")
        (tmp / "index.html").write_text(page)
        (tmp / "summary.md").write_text(summary)
        write_parquet(loo_table(sets), tmp / "loo.parquet")
        if any(s.loo for s in sets):
            write_evaluation_replay(sets, tmp, (tmp / "loo.parquet").read_bytes())
        proposals = next_goals_csv(sets)
        if proposals is not None:
            (tmp / NEXT_GOALS).write_text(proposals)

    write_atomic_dir(out, fill, "report")
    return sets


FOXGLOVE_LAYOUT = "evaluation.layout.json"
"""Foxglove layout shipped beside ``evaluation.mcap``: the 3-D scene, the landing error per fold, the fold table."""


def foxglove_layout() -> dict[str, Any]:
    """A Foxglove layout (import it in Foxglove's layout menu) for ``evaluation.mcap``."""
    return {
        "configById": {
            "3D!evaluation": {
                "followTf": "world",
                "topics": {t: {"visible": True} for t in (
                    "/evaluation/markers", "/evaluation/recorded/hand", "/evaluation/synthesized/hand",
                    "/evaluation/recorded/ball", "/evaluation/synthesized/ball", "/evaluation/goal")},
                "layers": {"grid": {"visible": True, "frameLocked": True, "layerId": "foxglove.Grid", "size": 10,
                                    "divisions": 10, "position": [0, 0, 0], "rotation": [0, 0, 0], "order": 1}},
            },
            "Plot!landing": {
                "title": "landing error per fold (m)",
                "paths": [{"value": "/evaluation/landing_error_m.data", "enabled": True,
                           "timestampMethod": "receiveTime", "label": "landing error (m)"}],
                "showLegend": True, "xAxisVal": "timestamp",
            },
            "Plot!hand": {
                "title": "hand height (m): recorded and synthesized",
                "paths": [{"value": "/evaluation/recorded/hand.pose.position.z", "enabled": True,
                           "timestampMethod": "receiveTime", "label": "recorded"},
                          {"value": "/evaluation/synthesized/hand.pose.position.z", "enabled": True,
                           "timestampMethod": "receiveTime", "label": "synthesized"}],
                "showLegend": True, "xAxisVal": "timestamp",
            },
            "Table!folds": {"topicPath": "/evaluation/fold"},
        },
        "globalVariables": {},
        "userNodes": {},
        "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1},
        "layout": {
            "direction": "row",
            "first": "3D!evaluation",
            "second": {"direction": "column", "first": "Plot!landing",
                       "second": {"direction": "column", "first": "Plot!hand", "second": "Table!folds"}},
            "splitPercentage": 60,
        },
    }  # fmt: skip


def write_evaluation_replay(sets: list[SetReport], folder: Path, table: bytes) -> None:
    """``evaluation.mcap`` (fold after fold, every set with leave-one-out), its Foxglove layout and
    ``evaluation.rrd``, into ``folder``."""
    folds: list[Fold] = []
    summaries: dict[str, Any] = {}
    for s in sets:
        method = s.library.manifest.default_method
        rows = [r for r in s.loo if r.method == method]
        if not rows:
            continue
        flights = (s.segmentation or {}).get("flights")
        start = folds[-1].end_ns + round(FOLD_GAP_S * 1e9) if folds else 0
        folds += folds_of(s.name, s.library, s.demos, rows, flights, start)
        (d,) = evaluate.loo_summary(rows)  # one method
        summaries[s.name] = {"method": method, "mode": s.loo_mode, "folds": len(rows), "refused": d["refused"],
                             "landing_mean_m": d["landing_mean_m"], "landing_max_m": d["landing_max_m"],
                             "hand_rms_mean_m": d["hand_rms_mean_m"]}  # fmt: skip
    if not folds:
        return
    meta = {"sets": json.dumps(summaries), "units": "m, s; frame world (REP 103)",
            "layout": FOXGLOVE_LAYOUT}  # fmt: skip
    write_evaluation(folder / "evaluation.mcap", folds, meta, table, atomic=False)
    (folder / FOXGLOVE_LAYOUT).write_text(json.dumps(foxglove_layout(), indent=2) + "\n")
    write_scene(evaluation_scene(folds), folder / "evaluation.rrd")


def evaluation_scene(folds: list[Fold]) -> Scene:
    """The folds as a Rerun scene on one timeline: recorded and synthesized throws, fold after fold."""
    scene = Scene("leave-one-out evaluation", "evaluation.mcap", {"recorded": [], "synthesized": []})
    for k, f in enumerate(folds):
        t0 = f.start_ns * 1e-9
        r = f.recorded
        speed = np.linalg.norm(np.gradient(r.hand, r.t, axis=0), axis=1)
        rel = None if r.release is None or r.release_t is None else (t0 + r.release_t, r.release, np.zeros(3))
        ball = None if r.ball is None or r.ball_t is None or r.release_t is None else (
            t0 + r.release_t + r.ball_t, r.ball)  # fmt: skip
        name = f"fold_{k + 1:03d}_{f.example_id}"
        scene.groups["recorded"].append(Throw(name, t0 + r.t, r.hand, speed, f.goal, rel, None, ball))
        syn = f.synthesized
        if syn is not None:
            ts = syn.ns.astype(np.float64) * 1e-9
            srel = None if syn.release is None or syn.release_ns is None else (syn.release_ns * 1e-9, syn.release,
                                                                              np.zeros(3))  # fmt: skip
            flight = None if syn.flight is None or syn.flight_ns is None else (
                syn.flight_ns.astype(np.float64) * 1e-9, syn.flight)  # fmt: skip
            scene.groups["synthesized"].append(
                Throw(name, ts, syn.hand, np.linalg.norm(syn.hand_velocity, axis=1), f.goal, srel, flight)
            )
        err = f.landing_error_m
        scene.notes.append(f"fold {k + 1} ({f.example_id}) at {t0:.2f} s: landing error "
                           + (f"{err * 100:.2f} cm" if np.isfinite(err) else "none"))  # fmt: skip
    return scene


def loo_table(sets: list[SetReport]) -> pa.Table:
    """Leave-one-out rows of every set as the table of ``schemas/evaluation.json``."""
    rows = [(s, r) for s in sets for r in s.loo]
    nan_none = lambda v: None if not np.isfinite(v) else float(v)  # noqa: E731
    cols: dict[str, Any] = {
        "set": [s.name for s, _ in rows],
        "mode": [s.loo_mode for s, _ in rows],
        "example_id": [r.example_id for _, r in rows],
        "method": [r.method for _, r in rows],
        "goal": [[float(g) for g in r.goal] for _, r in rows],
    }
    for key in ("trajectory_rms", "hand_rms_m", "duration_error_s", "release_error_s", "landing_error_m"):
        cols[key] = [nan_none(getattr(r, key)) for _, r in rows]
    cols["refused"] = [r.refused for _, r in rows]
    tab = make_table("evaluation", "loo", cols)
    validate_table(tab, "evaluation", "loo", "loo.parquet")
    return tab
