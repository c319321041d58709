"""Mutation fuzzing of the readers through the real CLI entry point, in-process.

``python -m tests.fuzz --files N --seed S`` (``make fuzz``) runs a campaign over the shipped recordings
and a library manifest and prints a table of outcomes; the suite runs a short one (``tests/test_fuzz.py``).
``--mocap`` fuzzes the third-party motion-capture exports in ``../shared/data/external/mocap-exports``.
Outcomes: ``ok`` (exit 0), ``error`` (a one-line error, exit 1 or 2), ``traceback`` (any other exception
or an internal error), ``warning`` (a Python warning printed among the lines: a value left unchecked),
``hang`` (longer than the time limit).
"""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import warnings
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from pipeline.cli import cli

REPO = Path(__file__).resolve().parents[1]
SIM = REPO / "recordings" / "sim"
EXPORTS = REPO.parent / "shared" / "data" / "external" / "mocap-exports"
MOCAP = {  # a file of each format and a map that names one of its points as the hand
    "c3d/ezc3d_Vicon.c3d": '[hand]\nmarker = "boite:gauche_ext"\n',
    "c3d/ezc3d_Qualisys.c3d": '[hand]\nmarker = "L_IAS"\n',
    "bvh/bandai_punch_normal_001.bvh": '[hand]\nsegment = "Hand_R"\n',
    "trc/pyomeca_markers.trc": '[hand]\nmarker = "ASISl"\n',
    "csv/motive_test_markers_enabled.csv": '[hand]\nmarker = "Unlabeled 1036"\n',
    "csv/pyomeca_markers_nexus.csv": '[hand]\nmarker = "boite:gauche_ext"\n',
}
KINDS = ("bitflip", "byterun", "truncate", "zeros", "header")


def mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    """One mutation of ``data``: a flipped bit, a run of random or zero bytes, a cut, or a flipped header bit."""
    buf = bytearray(data)
    n = len(buf)
    if kind == "bitflip":
        k = int(rng.integers(n))
        buf[k] ^= 1 << int(rng.integers(8))
    elif kind == "header":
        k = int(rng.integers(min(n, 4096)))
        buf[k] ^= 1 << int(rng.integers(8))
    elif kind in ("byterun", "zeros"):
        k, m = int(rng.integers(n)), int(rng.integers(1, 65))
        run = bytes(m) if kind == "zeros" else rng.integers(0, 256, m, dtype=np.uint8).tobytes()
        buf[k : k + m] = run[: n - k]
    else:
        return bytes(buf[: int(rng.integers(n))])
    return bytes(buf)


class Hang(Exception):
    pass


def _alarm(signum: int, frame: object) -> None:
    raise Hang


def outcome(args: list[str], limit_s: float = 60.0) -> tuple[str, str]:
    """Run the CLI on ``args``: (``ok`` | ``error`` | ``traceback`` | ``hang``, detail)."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, limit_s)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")  # each run's warnings, not only the first at each place
            res = CliRunner().invoke(cli, args, catch_exceptions=True)
    except Hang:
        return "hang", " ".join(args)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    if isinstance(res.exception, Hang):
        return "hang", " ".join(args)
    if res.exception is not None and not isinstance(res.exception, SystemExit):
        return "traceback", f"{type(res.exception).__name__}: {res.exception}"
    if "internal error" in res.output or "Traceback" in res.output:
        return "traceback", res.output.strip().splitlines()[-1]
    warned = [f"{w.category.__name__}: {w.message} ({Path(w.filename).name}:{w.lineno})" for w in caught]
    warned += [ln.strip() for ln in res.output.splitlines() if "Warning:" in ln]
    if warned:
        return "warning", warned[0]
    if res.exit_code == 0:
        return "ok", ""
    lines = [ln for ln in res.output.strip().splitlines() if ln.startswith("Error")]
    return "error", lines[-1] if lines else res.output.strip()[-200:]


def campaign(
    sources: list[Path], n: int, seed: int, work: Path, commands: tuple[str, ...] = ("inspect", "ingest")
) -> Iterator[tuple[str, str, str, str]]:
    """``n`` mutated files from ``sources`` run through ``commands``: (file, command, outcome, detail)."""
    rng = np.random.default_rng(seed)
    data = {p: p.read_bytes() for p in sources}
    maps = {}
    for p in sources:
        rel = p.relative_to(EXPORTS).as_posix() if p.is_relative_to(EXPORTS) else None
        if rel in MOCAP:
            maps[p] = work / f"map_{p.stem}.toml"
            maps[p].write_text(MOCAP[rel])
        else:
            maps[p] = SIM / "topic_map.toml"
    for i in range(n):
        src = sources[i % len(sources)]
        kind = KINDS[int(rng.integers(len(KINDS)))]
        path = work / f"m{i:05d}_{kind}{src.suffix}"
        path.write_bytes(mutate(data[src], kind, rng))
        for cmd in commands:
            if cmd == "inspect":
                args = ["inspect", str(path)]
            elif cmd == "ingest":
                args = ["ingest", str(path), "--map", str(maps[src]), "--out", str(work / f"o{i:05d}"), "--quiet"]
            else:  # a library manifest, read by synthesize
                lib = work / f"lib{i:05d}"
                args = ["synthesize", str(lib), "--goal", "3,1", "--out", str(work / f"t{i:05d}.mcap")]
            got, detail = outcome(args)
            yield path.name, cmd, got, detail
        path.unlink()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--files", type=int, default=2000, help="mutated files")
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--mocap", action="store_true", help="the third-party motion-capture exports instead")
    args = ap.parse_args(argv)
    if args.mocap and not EXPORTS.is_dir():
        print(f"skipped: {EXPORTS} is absent")
        return 0
    sources = [EXPORTS / k for k in MOCAP] if args.mocap else [SIM / "session_00.mcap", SIM / "session_00.bag"]
    counts: Counter[tuple[str, str]] = Counter()
    bad: list[tuple[str, str, str, str]] = []
    with tempfile.TemporaryDirectory() as tmp:
        for row in campaign(sources, args.files, args.seed, Path(tmp)):
            counts[(row[1], row[2])] += 1
            if row[2] in ("traceback", "warning", "hang"):
                bad.append(row)
                print(*row, sep=" | ", file=sys.stderr)
    outcomes = ("ok", "error", "traceback", "warning", "hang")
    print("| command | " + " | ".join(outcomes) + " |\n|---|---|---|---|---|---|")
    for cmd in ("inspect", "ingest"):
        print(f"| {cmd} | " + " | ".join(str(counts[(cmd, o)]) for o in outcomes) + " |")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
