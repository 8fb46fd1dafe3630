"""Output paths as users give them, checked before a command spends time on its work."""

from __future__ import annotations

import os
from pathlib import Path

from sensorimotor.cli.errors import UsageError

__all__ = ["output_file", "output_folder"]


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def output_file(flag: str, value: str | Path) -> Path:
    """The file ``flag`` names, to be written: its folder must exist and be writable, and it
    must not be a folder (:class:`UsageError` naming the flag otherwise)."""
    path = Path(value)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"{flag} {value}: the folder {folder} does not exist")
    if path.is_dir():
        raise UsageError(f"{flag} {value} is a folder; allowed: a file name")
    if not _writable(folder) and not (path.is_file() and os.access(path, os.W_OK)):
        raise UsageError(f"{flag} {value}: the folder {folder} is not writable (permission denied)")
    return path


def output_folder(flag: str, value: str | Path) -> Path:
    """The folder ``flag`` names, to be written into (made if absent): refused if it is a
    file, or exists and is not writable, or cannot be made."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {value} is a file; allowed: a folder (made if absent)")
    if path.is_dir():
        if not _writable(path):
            raise UsageError(f"{flag} {value}: the folder is not writable (permission denied)")
        return path
    try:
        path.mkdir(parents=True)
    except FileExistsError:  # made meanwhile, or a part of the path is a file
        if not path.is_dir():
            raise UsageError(f"{flag} {value}: a part of the path is a file") from None
    except NotADirectoryError:
        raise UsageError(f"{flag} {value}: a part of the path is a file, not a folder") from None
    except PermissionError:
        raise UsageError(f"{flag} {value}: cannot make the folder (permission denied)") from None
    return path
