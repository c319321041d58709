"""Progress reporting for long loops: stages take a ``progress(iterable, desc, total)`` wrapper (the CLI
passes a tqdm bar on a terminal) and default to :func:`no_progress`."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

Progress = Callable[[Iterable[Any], str, int], Iterable[Any]]


def no_progress(it: Iterable[Any], desc: str, total: int) -> Iterable[Any]:
    return it
