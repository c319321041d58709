"""Short summaries of the API's objects for people and notebooks: a one-line ``repr`` and an HTML table."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["MAX_REPR", "goal_spans", "html_summary", "line_summary", "span"]

MAX_REPR = 2000
"""No summary is longer: a repr is read, not scrolled."""


def span(a: NDArray[np.float64], unit: str = "", fmt: str = ".3g") -> str:
    """``lo..hi unit`` of the finite values (``none`` without one)."""
    a = np.asarray(a, dtype=np.float64)
    a = a[np.isfinite(a)]
    if not a.size:
        return "none"
    return f"{a.min():{fmt}}..{a.max():{fmt}}" + (f" {unit}" if unit else "")


def goal_spans(
    names: list[str] | tuple[str, ...], units: list[str] | tuple[str, ...], goals: NDArray[np.float64]
) -> str:
    """``name lo..hi unit`` of each goal dimension."""
    return ", ".join(
        f"{name} {span(goals[:, k], unit)}" for k, (name, unit) in enumerate(zip(names, units, strict=False))
    )


def line_summary(kind: str, head: str, items: dict[str, str]) -> str:
    """``<Kind head: key value, ...>``, cut to :data:`MAX_REPR` characters."""
    text = f"<{kind} {head}: " + ", ".join(f"{k} {v}" for k, v in items.items()) + ">"
    return text if len(text) <= MAX_REPR else text[: MAX_REPR - 5] + " ...>"


def html_summary(kind: str, head: str, items: dict[str, str]) -> str:
    """The same as an HTML table, for Jupyter's ``_repr_html_``."""
    import html

    rows = "".join(f"<tr><th style='text-align:left'>{html.escape(k)}</th><td style='text-align:left'>"
                   f"{html.escape(v)}</td></tr>" for k, v in items.items())  # fmt: skip
    return f"<b>{html.escape(kind)}</b> {html.escape(head)}<table>{rows}</table>"
