"""``pipeline build``: a common-knot movement library from a demonstrations folder (paper §III-A, §III-C).

The work is :meth:`pipeline.domain.library.Library.build`; this stage reads the demonstrations and
writes the library folder (``schemas/library.json``), its source stored relative to it.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.library import BuildOptions, Library
from pipeline.domain.synthesis import with_uncertainty
from pipeline.io.atomic import check_output


def limits_line(library: Library) -> str | None:
    """Joint-space libraries: one line on the examples' use of the arm's joint limits, or None."""
    uses = library.limit_use()
    if not uses:
        return None
    over = [(library.ids[i], u.exceeded[0]) for i, u in enumerate(uses) if u.exceeded]
    speed = max(float((u.peak_speed / u.speed_limit).max()) for u in uses)
    acc = [float((u.peak_acceleration / u.acceleration_limit).max()) for u in uses if u.acceleration_limit is not None]
    line = f"joint limits: {len(uses) - len(over)} of {len(uses)} examples within every limit (peak speed {speed:.2f}x"
    line += f", acceleration {max(acc):.2f}x)" if acc else ", no acceleration limits known)"
    if over:
        line += f"; e.g. {over[0][0]}: {over[0][1]}"
    return line


def uncertainty_line(library: Library) -> str | None:
    """Throws: one line on the landing radius model and its calibration, or None."""
    u = library.manifest.uncertainty
    if u is None:
        return None
    return (
        f"landing radius ({u.quantile:.0%}): {u.ratio:.3g} x (spacing {u.spacing:.3g} m + distance to the nearest "
        f"example + 2 x extrapolation), from {u.n_folds} leave-one-out folds; holds for {u.coverage:.0%} of them "
        "held out in turn"
    )


def run(demos_path: Path, out: Path, options: BuildOptions, force: bool = False) -> Library:
    """Build the library of the demonstrations at ``demos_path`` and write it to ``out``."""
    check_output(out, "library", [demos_path], force)
    # no reference kept here: the build frees the recorded samples once it has them in the library frame
    library = Library.build(Demonstrations.read(demos_path), options, source=Path(demos_path))
    library = with_uncertainty(library)
    library.save(out, overwrite=force)
    return library
