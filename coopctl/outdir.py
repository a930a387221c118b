"""Output folders written atomically, checked before the work.

A command's outputs are written into a temporary folder and moved into place when all of them
are done, so that an error, an interrupt or a crash never leaves a half-written folder, and a
re-run never leaves a stale file of the previous run (an old ``animation.gif``).  A marker file,
``.coopctl-output``, records that coopctl wrote the folder and which files: coopctl replaces a
folder only when its marker says so and it holds nothing else, and it never deletes a folder it
did not create.

The ``--out`` folder may be

- new (its missing parents are created, and removed again if the command fails);
- an existing empty folder (the user's: the outputs are moved into it, the folder itself stays);
- a folder an earlier coopctl command wrote (replaced as a whole, or, if the user made it,
  its coopctl files are replaced).

Anything else (a file, a folder holding other files, an unwritable place) is refused before any
simulation, as a :class:`coopctl.spec.ConfigError` naming ``--out``.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from . import __version__
from .spec import ConfigError

__all__ = ["MARKER", "OutputFolder", "staged_output", "record_file", "check_writable_folder"]

MARKER = ".coopctl-output"
"""Name of the marker file in every folder coopctl writes."""


def _read_marker(folder: Path) -> dict | None:
    try:
        data = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    if not (isinstance(data, dict) and data.get("written_by") == "coopctl"
            and isinstance(data.get("files"), list)):
        return None
    return data


def _write_marker(folder: Path, files: list[str], created: bool, command: str) -> None:
    text = json.dumps({"written_by": "coopctl", "version": __version__, "command": command,
                       "created_folder": created, "files": sorted(files)}, indent=1) + "\n"
    _atomic_text(folder / MARKER, text)


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def record_file(folder: str | Path, name: str) -> None:
    """Add ``name`` to the marker of a coopctl folder (e.g. ``animation.gif`` written later), so
    that a re-run knows the file is coopctl's and replaces it."""
    folder = Path(folder)
    data = _read_marker(folder)
    if data is not None and name not in data["files"]:
        _write_marker(folder, [*data["files"], name], bool(data.get("created_folder")), data.get("command", ""))


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p):
        if p.parent == p:
            break
        p = p.parent
    return p


def _why(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def check_writable_folder(out: str | Path, flag: str = "--out") -> None:
    """Check, without writing anything, that ``out`` can be (or is) a folder to write in.

    Used by commands that write into an existing folder on purpose (a resumable sweep).
    """
    path = Path(os.path.abspath(out))
    if os.path.lexists(path) and not path.is_dir():
        raise ConfigError(f"{flag} {out}: exists and is not a folder; allowed a new or existing folder")
    base = _nearest_existing(path)
    if not base.is_dir():
        raise ConfigError(f"{flag} {out}: {base} is a file, so the folder cannot be made there")
    # access() rather than a probe file, which would change the folder's modification time;
    # it also reports a read-only file system, even to root
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {out}: cannot write in {base} (permission denied or read-only)")


class OutputFolder:
    """The ``--out`` folder of one command: checked, staged, then committed or discarded.

    Parameters
    ----------
    out
        The folder the user named.
    command
        The command writing it (recorded in the marker).
    flag
        The option that named it, for messages.
    """

    def __init__(self, out: str | Path, command: str, flag: str = "--out") -> None:
        self.given = str(out)
        self.path = Path(os.path.abspath(out))
        self.command = command
        self.flag = flag
        self.mode = ""          # "new", "replace" (a folder coopctl made) or "adopt" (the user's)
        self.old_files: list[str] = []
        self.stage: Path | None = None
        self._made_parents: list[Path] = []

    def _error(self, text: str) -> ConfigError:
        return ConfigError(f"{self.flag} {self.given}: {text}")

    def check(self) -> None:
        """Decide how the folder will be written, or raise :class:`ConfigError`; writes nothing."""
        p = self.path
        if p.is_symlink():
            raise self._error("is a symbolic link; allowed a new folder, an empty folder or one coopctl wrote")
        if os.path.lexists(p) and not p.is_dir():
            raise self._error("exists and is not a folder; allowed a new folder, an empty folder or one "
                              "coopctl wrote")
        if not p.exists():
            base = _nearest_existing(p.parent)
            if not base.is_dir():
                raise self._error(f"{base} is a file, so the folder cannot be made there")
            self.mode = "new"
            return
        try:
            entries = sorted(os.listdir(p))
        except OSError as exc:
            raise self._error(f"cannot list the folder ({_why(exc)})") from None
        marker = _read_marker(p) if MARKER in entries else None
        ours = set(marker["files"]) if marker else set()
        foreign = [e for e in entries if e != MARKER and e not in ours]
        if foreign:
            what = "holds files coopctl did not write" if marker or not entries else "is not empty"
            raise self._error(f"{what} (e.g. {foreign[0]!r}); allowed a new folder, an empty folder or one "
                              "coopctl wrote (choose another --out, or remove them)")
        if marker is not None and marker.get("created_folder"):
            self.mode = "replace"
        else:
            self.mode = "adopt"
        self.old_files = [e for e in entries if e != MARKER]

    def open(self) -> Path:
        """Create the temporary folder (the real test that the place is writable); return it."""
        if not self.mode:
            self.check()
        p = self.path
        try:
            if self.mode == "adopt":
                # the user's folder: stage inside it, so only it needs to be writable
                where = p
            else:
                where = p.parent
                missing = []
                q = where
                while not q.exists():
                    missing.append(q)
                    q = q.parent
                for d in reversed(missing):
                    d.mkdir()
                    self._made_parents.append(d)
            self.stage = Path(tempfile.mkdtemp(prefix=f".{p.name}.coopctl-tmp-", dir=where))
            # mkdtemp makes the folder private (0700); the output folder gets the usual mode
            os.chmod(self.stage, 0o777 & ~_umask())
        except OSError as exc:
            self._remove_parents()
            raise self._error(f"cannot write there ({_why(exc)})") from None
        return self.stage

    def commit(self) -> None:
        """Move the staged outputs into place, with their marker; remove what they replace."""
        stage, p = self.stage, self.path
        if stage is None:
            raise RuntimeError("commit() before open()")
        files = sorted(e for e in os.listdir(stage) if e != MARKER)
        try:
            if self.mode == "adopt":
                for name in self.old_files:
                    if name not in files:  # a stale output of the previous run
                        _remove(p / name)
                for name in files:
                    target = p / name
                    if target.is_dir() and not (stage / name).is_dir():
                        _remove(target)
                    os.replace(stage / name, target)
                _write_marker(p, files, False, self.command)
                os.rmdir(stage)
            else:
                _write_marker(stage, files, True, self.command)
                if self.mode == "replace" and p.exists():
                    old = Path(tempfile.mkdtemp(prefix=f".{p.name}.coopctl-old-", dir=p.parent))
                    os.replace(p, old)  # onto the empty temporary folder
                    os.replace(stage, p)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    os.replace(stage, p)
        except OSError as exc:
            self.discard()
            raise self._error(f"cannot move the outputs into place ({_why(exc)})") from None
        self.stage = None

    def discard(self) -> None:
        """Remove the temporary folder and any parent folder this command made."""
        if self.stage is not None:
            shutil.rmtree(self.stage, ignore_errors=True)
            self.stage = None
        self._remove_parents()

    def _remove_parents(self) -> None:
        for d in reversed(self._made_parents):
            with contextlib.suppress(OSError):
                d.rmdir()  # only if still empty
        self._made_parents = []


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def staged_output(out: str | Path, command: str, flag: str = "--out") -> Iterator[Path]:
    """Context manager: yield a temporary folder to write into; on success move it to ``out``.

    On any exception (and on an interrupt) the temporary folder is removed and ``out`` is left
    as it was.  Call :meth:`OutputFolder.check` first to refuse a bad ``out`` before the work.
    """
    folder = out if isinstance(out, OutputFolder) else OutputFolder(out, command, flag)
    stage = folder.open()
    try:
        yield stage
    except BaseException:
        folder.discard()
        raise
    folder.commit()
