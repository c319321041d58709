"""Open a report page in a real headless Chromium and read back what it rendered.

The report page counts, once loaded, the figures that decoded (``data-figures-loaded`` and
``data-figures-total`` on ``<body>``); this runs the page in the browser, returns those counts and
can take a full-page screenshot. ``python -m pipeline.io.browser PAGE.html [SHOT.png]`` checks a
page from the command line (exit status 1 if a figure is missing).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import PipelineError

# No network, no first-run or background services: the page is a local file.
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--allow-file-access-from-files",
)


class BrowserError(PipelineError, RuntimeError):
    """No browser, or a page it could not render."""


@dataclass(frozen=True)
class PageCheck:
    total: int
    loaded: int
    broken: tuple[str, ...]
    title: str

    @property
    def ok(self) -> bool:
        return self.total > 0 and self.loaded == self.total


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess[str]:
    exe = find_chromium()
    if exe is None:
        raise BrowserError("no Chromium found (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="chromium-") as profile:
        return subprocess.run(
            [exe, *FLAGS, f"--user-data-dir={profile}", *args],
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )


def check_page(page: Path, timeout: float = 60.0) -> PageCheck:
    """Load ``page`` in headless Chromium, let its scripts run, and read the figure counts it set."""
    url = Path(page).resolve().as_uri()
    res = _run(["--virtual-time-budget=15000", "--dump-dom", url], timeout)
    body = re.search(r"<body([^>]*)>", res.stdout)
    if res.returncode != 0 or body is None:
        raise BrowserError(f"{page}: Chromium did not render the page (exit {res.returncode}): {res.stderr[-300:]}")
    attrs = dict(re.findall(r'([\w-]+)="([^"]*)"', body.group(1)))
    if "data-figures-total" not in attrs:
        raise BrowserError(f"{page}: the page's figure check did not run (no data-figures-total on <body>)")
    title = re.search(r"<title>(.*?)</title>", res.stdout, re.S)
    return PageCheck(
        int(attrs["data-figures-total"]),
        int(attrs.get("data-figures-loaded", 0)),
        tuple(attrs.get("data-figures-broken", "").split()),
        title.group(1) if title else "",
    )


def screenshot(page: Path, out: Path, width: int = 1400, height: int = 6000, timeout: float = 60.0) -> Path:
    """A PNG of the rendered page (``width`` x ``height`` CSS pixels)."""
    res = _run(
        [
            f"--window-size={width},{height}",
            f"--screenshot={Path(out).resolve()}",
            "--virtual-time-budget=15000",
            Path(page).resolve().as_uri(),
        ],
        timeout,
    )
    if res.returncode != 0 or not Path(out).is_file():
        raise BrowserError(f"{page}: Chromium took no screenshot (exit {res.returncode}): {res.stderr[-300:]}")
    return Path(out)


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python -m pipeline.io.browser PAGE.html [SHOT.png]", file=sys.stderr)
        return 2
    try:
        check = check_page(Path(argv[0]))
        if len(argv) > 1:
            screenshot(Path(argv[0]), Path(argv[1]))
    except BrowserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    print(
        f"{argv[0]}: '{check.title}', {check.loaded} of {check.total} figures rendered in Chromium"
        + (f"; broken: {' '.join(check.broken)}" if check.broken else "")
    )
    return 0 if check.ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
