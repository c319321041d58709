"""``pipeline simulate``: the paper's designed throwing demonstrations on a grid of basket positions,
as demonstrations tables or as the raw recordings a lab would make of them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.core.session import SessionOptions, simulate_session
from pipeline.core.throw_design import ThrowScenario
from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.designed import simulate_grid
from pipeline.io import mocap_recording
from pipeline.io.atomic import check_output
from pipeline.io.tables import write_atomic_dir


def run(spacing: float, out: Path, force: bool = False) -> Demonstrations:
    """Write the designed demonstrations of a grid of ``spacing`` m to ``out``."""
    check_output(out, "demonstrations", (), force)
    demos = simulate_grid(spacing)
    demos.write(out)
    return demos


def simulate_recordings(
    spacing: float,
    out: Path,
    throws_per_file: int = 5,
    options: SessionOptions = SessionOptions(),
    formats: tuple[str, ...] = ("mcap", "bag"),
    seed: int = 0,
    scenario: ThrowScenario = ThrowScenario(),
    bag_files: int | None = None,
    force: bool = False,
) -> list[Path]:
    """Continuous recordings of the grid's throws (baskets in random order), ``throws_per_file`` per file.

    Writes ``session_NN.mcap`` and/or ``session_NN.bag``, ``topic_map.toml`` and ``truth.json`` (the
    true start, end and release time of every throw, its goal and where the ball landed) into ``out``.
    ``bag_files`` limits the ROS 1 bags to the first sessions (all by default).
    """
    check_output(out, "recordings", (), force)
    rng = np.random.default_rng(seed)
    goals = scenario.area_grid(spacing)[rng.permutation(len(scenario.area_grid(spacing)))]
    chunks = [goals[i : i + throws_per_file] for i in range(0, len(goals), throws_per_file)]

    def fill(tmp: Path) -> None:
        truth = []
        for k, chunk in enumerate(chunks):
            session = simulate_session(chunk, scenario, options, seed=seed + k)
            name = f"session_{k:02d}"
            if "mcap" in formats:
                mocap_recording.write_mcap(session, tmp / f"{name}.mcap", options.latency_ms, seed + k)
            if "bag" in formats and (bag_files is None or k < bag_files):
                mocap_recording.write_bag(session, tmp / f"{name}.bag", options.latency_ms, seed + k)
            epoch = mocap_recording.EPOCH_NS / 1e9
            truth.append(
                {
                    "recording": name,
                    "epoch_s": epoch,
                    "rate_hz": options.rate_hz,
                    "throws": [
                        {
                            "start_s": epoch + t.start_s,
                            "end_s": epoch + t.end_s,
                            "release_s": epoch + t.release_s,
                            "goal": list(t.goal),
                            "basket_height_m": scenario.basket_height,
                            "landing": list(t.landing),
                            "hit": t.hit,
                        }
                        for t in session.throws
                    ],
                }
            )
        (tmp / "topic_map.toml").write_text(mocap_recording.TOPIC_MAP)
        (tmp / "truth.json").write_text(json.dumps(truth, indent=2))

    write_atomic_dir(out, fill, "recordings")
    return sorted(p for p in out.iterdir() if p.suffix in (".mcap", ".bag"))
