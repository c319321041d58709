"""Shared fixtures: designed demonstrations and libraries built from them, once per session."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.designed import simulate_grid
from pipeline.domain.library import BuildOptions, Library

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"


@pytest.fixture(scope="session", autouse=True)
def ray_temp_dir() -> Iterator[None]:
    """The Ray instances the tests start keep their sessions, sockets and logs in a folder of their own
    (short: socket paths are limited to 107 bytes), not in a user's /tmp/ray; removed at the end."""
    folder = tempfile.mkdtemp(prefix="throwlib-ray-", dir="/tmp" if Path("/tmp").is_dir() else None)
    before = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = folder
    yield
    if before is None:
        os.environ.pop("RAY_TMPDIR", None)
    else:
        os.environ["RAY_TMPDIR"] = before
    shutil.rmtree(folder, ignore_errors=True)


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
