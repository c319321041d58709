"""Shared fixtures: designed demonstrations and libraries built from them, once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.designed import simulate_grid
from pipeline.domain.library import BuildOptions, Library

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session")
def demos_1m() -> Demonstrations:
    return simulate_grid(1.0)


@pytest.fixture(scope="session")
def demos_05m() -> Demonstrations:
    return simulate_grid(0.5)


@pytest.fixture(scope="session")
def library_05m(demos_05m: Demonstrations) -> Library:
    return Library.build(demos_05m, BuildOptions())


@pytest.fixture(scope="session")
def library_dir(tmp_path_factory: pytest.TempPathFactory, library_05m: Library) -> Path:
    out = tmp_path_factory.mktemp("lib") / "library"
    library_05m.save(out)
    return out
