"""The one way this project writes an output: into a fresh temporary sibling, swapped into place when
complete, and only over a path that is this tool's own earlier output of the same kind.

- A folder output carries a marker file (:data:`MARKER`: kind and version). An existing path is
  replaced only when it is a complete output of the same kind (a folder with that marker, or a file
  :func:`check_output` recognises); a user's folder or file, an input of the same run or a parent of
  one is refused with a one-line error, and nothing on disk changes.
- The swap is one ``renameat2(RENAME_EXCHANGE)`` on Linux (the old output stays whole under the final
  name until the new one takes its place), two renames elsewhere.
- Temporaries are named after the writing process; those of processes that no longer run (a killed
  run) are removed by the next write beside them.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from pipeline.errors import PipelineError

__all__ = [
    "MARKER",
    "OutputError",
    "adopt_leftovers",
    "atomic_dir",
    "atomic_file",
    "check_output",
    "fill_dir",
    "write_bytes_atomic",
    "write_text_atomic",
]

MARKER = ".throwlib-output.json"
MARKER_VERSION = 1
TOOL = "throwlib-pipeline"
_TMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[^.]+\.(partial|old)$")


class OutputError(PipelineError, ValueError):
    """An output path the pipeline refuses to write (it would destroy data that is not its own output)."""


def check_suffix(path: Path, suffixes: tuple[str, ...], what: str) -> None:
    """Refuse an output file whose name says another format than the one written (``t.txt`` for an MCAP)."""
    if Path(path).suffix.lower() not in suffixes:
        raise OutputError(f"{path}: {what} is written, so the name must end in {' or '.join(suffixes)}")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_IN_USE: set[Path] = set()
"""The temporaries this process is writing."""

_LEFTOVERS: dict[Path, dict[str, list[Path]]] = {}
"""Per folder, the temporaries of dead processes by output name: each folder is listed once per process."""


def clean_leftovers(path: Path) -> None:
    """Remove temporaries beside ``path`` that processes no longer running left behind (a folder is listed
    once per process, so a batch writing thousands of files into it does not list it once per file)."""
    parent = Path(path).parent
    if not parent.is_dir():
        return
    key = parent.resolve()
    if key not in _LEFTOVERS:
        found: dict[str, list[Path]] = {}
        for p in parent.iterdir():
            m = _TMP.match(p.name)
            if m and not _alive(int(m["pid"])):
                found.setdefault(m["name"], []).append(p)
        _LEFTOVERS[key] = found
    for p in _LEFTOVERS[key].pop(Path(path).name, []):
        shutil.rmtree(p, ignore_errors=True) if p.is_dir() and not p.is_symlink() else p.unlink(missing_ok=True)


def _prefix(path: Path) -> str:
    return f".{path.name}.{os.getpid()}."


def read_marker(folder: Path) -> dict[str, object] | None:
    """The marker of one of our folder outputs, or None."""
    try:
        doc = json.loads((Path(folder) / MARKER).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("tool") == TOOL else None


def _is_relative(child: Path, parent: Path) -> bool:
    return child == parent or parent in child.parents


def check_output(
    out: Path,
    kind: str,
    inputs: Sequence[Path] = (),
    force: bool = False,
    recognise: Callable[[Path], bool] | None = None,
) -> None:
    """Refuse ``out`` unless it is new, or this tool's own output of ``kind`` (``recognise`` says so for a
    file), or ``force`` is given; never when it is an input of the run or a parent of one."""
    out = Path(out)
    target = out.resolve()
    for held, what in ((Path.cwd().resolve(), "the working directory"), (Path.home().resolve(), "the home folder")):
        if _is_relative(held, target):  # replacing it would pull the ground from under the user, --force or not
            where = what if held == target else f"a parent of {what}"
            raise OutputError(f"{out}: is {where}; choose another --out (nothing was changed)")
    for inp in inputs:
        src = Path(inp).resolve()
        if _is_relative(src, target):
            what = "an input of this run" if src == target else f"a parent of the input {inp}"
            raise OutputError(f"{out}: is {what}; choose another --out (nothing was changed)")
    if not out.exists() and not out.is_symlink():
        return
    if force:
        return
    if out.is_dir() and not out.is_symlink():
        marker = read_marker(out)
        if marker is not None and marker.get("kind") == kind:
            return
        if marker is not None:
            raise OutputError(f"{out}: holds a {marker.get('kind')} output, not {kind}; choose another --out")
        if not any(out.iterdir()):
            return
        raise OutputError(
            f"{out}: exists and is not an output of this tool; choose another --out or give --force "
            "(nothing was changed)"
        )
    if recognise is not None and out.is_file() and recognise(out):
        return
    raise OutputError(f"{out}: exists and is not this tool's {kind} output; choose another --out (nothing was changed)")


@contextmanager
def atomic_file(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it becomes ``path`` (permissions as a new file's)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(path)
    fd, name = tempfile.mkstemp(prefix=_prefix(path), suffix=".partial", dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        tmp.chmod(0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def new_file(path: Path) -> Iterator[Path]:
    """Yield ``path`` itself, removed again if the block fails: for files inside a folder that
    :func:`atomic_dir` swaps in whole, where a temporary name per file would be a second safety net."""
    path = Path(path)
    try:
        yield path
    except BaseException:
        path.unlink(missing_ok=True)
        raise


def adopt_leftovers(path: Path) -> list[Path]:
    """The temporaries that processes no longer running left beside ``path`` (a killed run's finished
    work), renamed as this process's own so that no other write removes them while this one reads them;
    the caller removes them when done (a run killed in turn leaves them for the next)."""
    out = Path(path)
    if not out.parent.is_dir():
        return []
    adopted = []
    for p in sorted(out.parent.iterdir()):
        m = _TMP.match(p.name)
        if not m or m["name"] != out.name or not p.is_dir() or p.is_symlink() or p in _IN_USE:
            continue
        if int(m["pid"]) == os.getpid() or not _alive(int(m["pid"])):  # own ones: an earlier call that failed
            mine = Path(tempfile.mkdtemp(prefix=_prefix(out), suffix=".old", dir=out.parent))
            os.replace(p, mine)
            adopted.append(mine)
    _LEFTOVERS.pop(out.parent.resolve(), None)  # listed before the renames: list again
    return adopted


@contextmanager
def atomic_dir(path: Path, kind: str | None = None, resumable: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success it replaces ``path``, marked as a ``kind`` output.
    A ``resumable`` write that is interrupted (Ctrl-C) or fails with an error whose ``resumable``
    attribute is true leaves its temporary for the next run to adopt (:func:`adopt_leftovers`); a killed
    one leaves it anyway."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    clean_leftovers(out)
    tmp = Path(tempfile.mkdtemp(prefix=_prefix(out), suffix=".partial", dir=out.parent))
    _IN_USE.add(tmp)
    try:
        tmp.chmod(0o777 & ~_umask())
        yield tmp
        if kind is not None:
            doc = {"tool": TOOL, "kind": kind, "version": MARKER_VERSION}
            (tmp / MARKER).write_text(json.dumps(doc) + "\n", encoding="utf-8")
        _swap_in(tmp, out)
    except BaseException as exc:
        if not (resumable and (isinstance(exc, KeyboardInterrupt) or getattr(exc, "resumable", False))):
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        _IN_USE.discard(tmp)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux ``renameat2``); False where the platform cannot."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    return fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0


def _swap_in(tmp: Path, out: Path) -> None:
    if not out.exists() and not out.is_symlink():
        tmp.rename(out)
        return
    if out.is_dir() and not out.is_symlink() and _exchange(tmp, out):
        shutil.rmtree(tmp)  # now the old output
        return
    old = out.with_name(f"{_prefix(out)}x.old")
    out.rename(old)
    tmp.rename(out)
    shutil.rmtree(old) if old.is_dir() and not old.is_symlink() else old.unlink()


def write_text_atomic(path: Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: Path, data: bytes) -> Path:
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def fill_dir(path: Path, fill: Callable[[Path], None], kind: str | None = None, resumable: bool = False) -> Path:
    """Create folder ``path`` by letting ``fill`` write into the temporary folder of :func:`atomic_dir`."""
    with atomic_dir(path, kind, resumable) as tmp:
        fill(tmp)
    return Path(path)
