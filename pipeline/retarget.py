"""``pipeline retarget``: Cartesian demonstrations -> joint-space demonstrations of a 7-DoF arm (Pinocchio IK).

The work is :func:`pipeline.domain.retargeting.retarget`; this stage reads and writes the folders.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.domain.demonstrations import Demonstrations
from pipeline.domain.retargeting import RetargetOptions, RetargetReport, retarget
from pipeline.io.atomic import check_output
from pipeline.io.executor import executor_of
from pipeline.progress import Progress


def run(
    demos_path: Path,
    out: Path,
    options: RetargetOptions,
    progress: Progress | None = None,
    force: bool = False,
    executor: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
) -> tuple[Demonstrations, RetargetReport]:
    """Retarget the demonstrations at ``demos_path`` and write the joint-space set (with ``report.md``,
    the retargeting tables and the URDF beside it) to ``out``: one task per example on ``executor``
    (``local`` with ``workers`` processes, by default this one alone, or ``ray``); the same folder."""
    check_output(out, "demonstrations", [demos_path, options.urdf], force)
    demos = Demonstrations.read(demos_path)
    with executor_of(executor, workers, ray_address) as runner:
        joint, report, arm = retarget(demos, options, progress, runner)
    joint.write(
        out,
        extra={"report.md": report.markdown(arm, options), "robot.urdf": arm.urdf},
        also={"retargeting": report.tables(options)},
        overwrite=force,
    )
    return joint, report
