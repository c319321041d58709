"""Compile every numerical kernel once (``make install`` runs this): ahead of time, the kernels a one-goal
synthesis calls, into an extension module that loads without numba (:mod:`pipeline.core.jit`); and all of
them into numba's on-disk cache.

numba compiles a kernel on its first call and caches it beside its source (``__pycache__``), keyed by
the source file and the CPU. Without this the first command after an install compiles for seconds
(12 s for ``synthesize``); after it the first run starts as fast as the second. The work is the
pipeline's own on a small designed set and on a shipped recording, in memory: a bulk read of an MCAP
and a ROS 1 bag, a library build with its radius model, synthesis by every method, leave-one-out, and
a joint-space library from retargeted throws.

Run: ``python -m pipeline.warmup``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from pipeline.core import jit
from pipeline.core.regression import METHODS
from pipeline.domain.designed import simulate_grid
from pipeline.domain.evaluation import leave_one_out
from pipeline.domain.library import Library
from pipeline.domain.retargeting import retarget
from pipeline.domain.synthesis import synthesize_many, with_uncertainty
from pipeline.io.topic_map import TopicMap
from pipeline.io.tracks import read_recording

__all__ = ["warm"]

RECORDINGS = Path(__file__).resolve().parents[1] / "recordings" / "sim"
"""The shipped recordings (in a source checkout; skipped where the package is installed without them)."""


def compile_ahead() -> str:
    """Build the ahead-of-time kernels; what happened, in a line (a failure leaves numba's builds)."""
    try:
        return f"ahead-of-time kernels: {jit.compile_ahead().name}"
    except Exception as exc:  # a compiler's output runs over many lines: its first says what failed
        why = next(iter(str(exc).splitlines()), "")
        return f"ahead-of-time kernels not built ({type(exc).__name__}: {why}); numba compiles them at first use"


def warm() -> float:
    """Run every compiled path once; returns the seconds it took (compiling, or loading the cache)."""
    t0 = time.perf_counter()
    jit.use_jit()
    topic_map = RECORDINGS / "topic_map.toml"
    if topic_map.is_file():
        tmap = TopicMap.load(topic_map)
        for name in ("session_00.mcap", "session_00.bag"):
            if (RECORDINGS / name).is_file():
                read_recording(RECORDINGS / name, tmap)
    demos = simulate_grid(1.0)
    lib = with_uncertainty(Library.build(demos))
    lo, hi = demos.goals.min(axis=0), demos.goals.max(axis=0)
    goals = lo + (hi - lo) * np.random.default_rng(0).random((64, demos.goals.shape[1]))
    for method in METHODS:
        synthesize_many(lib, goals, method).movement(0)
    leave_one_out(lib, demos)
    joint = retarget(demos)[0]
    synthesize_many(Library.build(joint), goals, allow_over_limits=True).movement(0)
    return time.perf_counter() - t0


if __name__ == "__main__":
    t_aot = time.perf_counter()
    print(f"{compile_ahead()} ({time.perf_counter() - t_aot:.1f} s)", file=sys.stderr)
    print(f"compiled kernels ready ({warm():.1f} s)", file=sys.stderr)
