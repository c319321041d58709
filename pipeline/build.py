"""``pipeline build``: a common-knot movement library from a demonstrations folder (paper §III-A, §III-C).

The work is :meth:`pipeline.domain.library.Library.build`; this stage reads the demonstrations and
writes the library folder (``schemas/library.json``), its source stored relative to it.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.library import BuildOptions, Library
from pipeline.io.atomic import check_output


def run(demos_path: Path, out: Path, options: BuildOptions, force: bool = False) -> Library:
    """Build the library of the demonstrations at ``demos_path`` and write it to ``out``."""
    check_output(out, "library", [demos_path], force)
    demos = Demonstrations.read(demos_path)
    library = Library.build(demos, options, source=Path(demos_path))
    library.save(out)
    return library
