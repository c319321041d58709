"""A fixed-seed mutation fuzz of the shipped recordings and of a library manifest through the real CLI
entry point (in-process): no traceback, no hang. ``make fuzz`` runs a longer campaign with other seeds."""

from __future__ import annotations

import shutil
from collections import Counter

import numpy as np
import pytest

from .fuzz import EXPORTS, MOCAP, SIM, campaign, mutate, outcome

pytestmark = pytest.mark.slow


def test_mutated_recordings_never_end_in_a_traceback(tmp_path):
    sources = [SIM / "session_00.mcap", SIM / "session_00.bag"]
    rows = list(campaign(sources, 64, seed=20261215, work=tmp_path))  # `make fuzz`: thousands
    counts = Counter((cmd, got) for _, cmd, got, _ in rows)
    bad = [r for r in rows if r[2] in ("traceback", "warning", "hang")]
    assert not bad, bad[:5]
    assert counts[("ingest", "error")] > 10 and counts[("inspect", "ok")] > 10  # the mutations do bite
    errors = [d for _, _, got, d in rows if got == "error"]
    assert all("\n" not in e and e.startswith("Error: ") for e in errors)
    assert not list(tmp_path.glob(".*partial"))  # nothing half-written


def test_mutated_manifests_never_end_in_a_traceback(tmp_path, library_dir):
    rng = np.random.default_rng(7)
    text = (library_dir / "manifest.json").read_bytes()
    got = Counter()
    for i in range(150):
        lib = tmp_path / f"lib{i}"
        shutil.copytree(library_dir, lib)
        (lib / "manifest.json").write_bytes(mutate(text, ("bitflip", "byterun", "truncate", "zeros")[i % 4], rng))
        kind, detail = outcome(["synthesize", str(lib), "--goal", "3,1", "--out", str(tmp_path / f"t{i}.mcap")])
        assert kind in ("ok", "error"), detail
        got[kind] += 1
        shutil.rmtree(lib)
    assert got["error"] > 50


@pytest.mark.skipif(not EXPORTS.is_dir(), reason="../shared/data/external/mocap-exports absent")
def test_mutated_mocap_exports_never_end_in_a_traceback_or_a_warning(tmp_path):
    """C3D, BVH, TRC, Motive and Nexus CSV from other software, mutated: a result or a one-line error."""
    rows = list(campaign([EXPORTS / k for k in MOCAP], 48, seed=20261218, work=tmp_path))  # `make fuzz`: more
    bad = [r for r in rows if r[2] in ("traceback", "warning", "hang")]
    assert not bad, bad[:5]
    counts = Counter(got for _, _, got, _ in rows)
    assert counts["error"] > 5 and counts["ok"] > 5  # the mutations do bite, and some files still read
    assert all("\n" not in d and d.startswith("Error: ") for _, _, got, d in rows if got == "error")
