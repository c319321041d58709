"""The ball's flight model of a demonstrations set or a library, with how it was obtained.

Segmentation fits it to the tracked ball (:func:`pipeline.core.flight_fit.fit_drag`); designed
throws carry the model they were designed with; everything that flies a ball (the aim, the
predicted landing, ``--max-miss``, leave-one-out, coverage) uses it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pipeline.core.ballistics import DRAG_FREE, BallisticsError, FlightModel
from pipeline.io.tables import DatasetError

__all__ = ["SOURCES", "BallFlight"]

SOURCES = ("fitted", "not significant", "no ball tracked", "given", "designed", "not recorded")
"""How a model was obtained: ``fitted`` to the tracked ball (drag significant); ``not significant``
(fitted, but the drag is statistically zero: drag-free); ``no ball tracked`` (drag-free assumed);
``given`` by the user; ``designed`` (simulated throws, the simulator's own model); ``not recorded``
(a set written before flight models were kept: drag-free)."""


@dataclass(frozen=True)
class BallFlight:
    """A flight model and its provenance.

    Attributes
    ----------
    model : FlightModel
        What flies the ball (drag constant k in 1/m, gravity in m/s^2).
    source : str
        One of :data:`SOURCES`.
    estimate, sigma : float
        The fitted drag constant and its standard error, 1/m (NaN unless fitted).
    flights, samples : int
        Tracked flights and ball samples the fit used (0 unless fitted).
    rms_m, rms_drag_free_m : float
        Median flight residual about the model and about a drag-free one, m (NaN unless fitted).
    """

    model: FlightModel = DRAG_FREE
    source: str = "not recorded"
    estimate: float = math.nan
    sigma: float = math.nan
    flights: int = 0
    samples: int = 0
    rms_m: float = math.nan
    rms_drag_free_m: float = math.nan

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise BallisticsError(f"unknown flight-model source {self.source!r}; one of {', '.join(SOURCES)}")

    def describe(self) -> str:
        """One line for people."""
        k = self.model.drag
        if self.source == "fitted":
            return (
                f"quadratic drag k = {k:.5f} +- {self.sigma:.5f} 1/m, fitted to {self.flights} tracked flights "
                f"({self.samples} ball samples; flight residual {self.rms_m * 1000:.2f} mm RMS, drag-free "
                f"{self.rms_drag_free_m * 1000:.2f} mm)"
            )
        if self.source == "not significant":
            return (
                f"drag-free: the drag fitted to {self.flights} tracked flights, k = {self.estimate:.5f} +- "
                f"{self.sigma:.5f} 1/m, is statistically zero (flight residual {self.rms_m * 1000:.2f} mm RMS)"
            )
        if self.source == "no ball tracked":
            return (
                "drag-free assumed: no ball flight is tracked, so no drag can be fitted; the examples' goals are "
                "their own landings (give the ball with --ball or --drag if it has drag)"
            )
        if self.source == "given":
            return f"{self.model.describe()} (given)"
        if self.source == "designed":
            return f"{self.model.describe()} (the simulator's)"
        return "drag-free (not recorded with this set)"

    def to_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return None if not math.isfinite(v) else float(v)

        return {
            "drag_per_m": self.model.drag,
            "gravity_m_s2": self.model.gravity,
            "source": self.source,
            "drag_estimate_per_m": num(self.estimate),
            "drag_sigma_per_m": num(self.sigma),
            "flights": self.flights,
            "samples": self.samples,
            "rms_m": num(self.rms_m),
            "rms_drag_free_m": num(self.rms_drag_free_m),
        }

    @staticmethod
    def from_dict(d: Any, where: str) -> BallFlight:
        """A validated model from :meth:`to_dict`'s document (``where`` names the file in errors)."""
        try:
            if not isinstance(d, dict):
                raise TypeError("not an object")

            def num(key: str) -> float:
                v = d.get(key)
                return math.nan if v is None else float(v)

            return BallFlight(
                model=FlightModel(float(d["drag_per_m"]), float(d["gravity_m_s2"])),
                source=str(d["source"]),
                estimate=num("drag_estimate_per_m"),
                sigma=num("drag_sigma_per_m"),
                flights=int(d.get("flights", 0)),
                samples=int(d.get("samples", 0)),
                rms_m=num("rms_m"),
                rms_drag_free_m=num("rms_drag_free_m"),
            )
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise DatasetError(f"{where}: not a ball flight model ({str(exc)[:80]})") from None
        except BallisticsError as exc:
            raise DatasetError(f"{where}: {exc}") from None
