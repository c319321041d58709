"""Progress reporting for long loops: stages take a ``progress(iterable, desc, total)`` wrapper (the CLI
passes a tqdm bar on a terminal) and default to :func:`no_progress`."""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

Progress = Callable[[Iterable[Any], str, int], Iterable[Any]]


def no_progress(it: Iterable[Any], desc: str, total: int) -> Iterable[Any]:
    return it


def as_progress(progress: bool | Progress | None) -> Progress:
    """What an API call's ``progress=`` gives: True a progress bar on stderr (tqdm), False or None
    none, or a ``progress(iterable, desc, total)`` wrapper of the caller's own."""
    if progress is None or progress is False:
        return no_progress
    if progress is True:

        def bar(it: Iterable[Any], desc: str, total: int) -> Iterable[Any]:
            from tqdm import tqdm

            return tqdm(it, desc=desc, total=total, unit="step")

        return bar
    return progress
