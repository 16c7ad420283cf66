"""Reproducible zip archives (FMUs, SSP packages): the same entries give the same bytes.

Every entry gets a fixed time stamp (1980-01-01 00:00:00, the earliest a zip can hold),
Unix permissions 0644 for files and 0755 for folders (so an archive unpacked by one user is
readable by every other; a zip made by :mod:`zipfile` from ``writestr`` is 0600), no extra
fields, and the entries are written in sorted order with each parent folder before its
contents. Nothing of the machine that wrote the archive (user, time, umask, file order on
disk) reaches it.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from pathlib import Path

__all__ = ["FIXED_TIME", "FILE_MODE", "FOLDER_MODE", "write_archive", "entries_of"]

FIXED_TIME = (1980, 1, 1, 0, 0, 0)
"""The time stamp of every entry (zip's epoch)."""

FILE_MODE = 0o644
"""Unix permissions of a file entry."""

FOLDER_MODE = 0o755
"""Unix permissions of a folder entry."""

_UNIX = 3  # create_system: the permissions in external_attr are Unix ones


def _folders(names: list[str]) -> list[str]:
    folders = set()
    for name in names:
        parts = name.split("/")[:-1]
        for depth in range(1, len(parts) + 1):
            folders.add("/".join(parts[:depth]) + "/")
    return sorted(folders)


def write_archive(target: Path, entries: Mapping[str, bytes], folders: bool = True) -> Path:
    """Write ``entries`` (archive name -> content) to the zip ``target``, reproducibly.

    Parameters
    ----------
    target : Path
        The archive written (replaced if it exists).
    entries : mapping of str to bytes
        File entries by their name in the archive ("binaries/linux64/X.so"); names use "/",
        are relative and do not end in "/".
    folders : bool
        Whether folder entries ("binaries/", "binaries/linux64/") are written too (0755); FMI
        tools do not need them, but ``unzip`` then creates the folders with the user's umask.

    Returns
    -------
    Path
        ``target``.
    """
    names = sorted(entries)
    for name in names:
        if not name or name.startswith("/") or name.endswith("/") or "\\" in name or ".." in name.split("/"):
            raise ValueError(f"not a relative file name for an archive entry: {name!r}")
    ordered = sorted([*names, *(_folders(names) if folders else [])])
    target.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(target, "w") as archive:
        for name in ordered:
            info = zipfile.ZipInfo(name, date_time=FIXED_TIME)
            info.create_system = _UNIX
            if name.endswith("/"):
                info.external_attr = (0o040000 | FOLDER_MODE) << 16 | 0x10  # S_IFDIR, MS-DOS folder bit
                info.compress_type = zipfile.ZIP_STORED
                archive.writestr(info, b"")
            else:
                info.external_attr = (0o100000 | FILE_MODE) << 16  # S_IFREG
                info.compress_type = zipfile.ZIP_DEFLATED
                archive.writestr(info, entries[name], compresslevel=9)
    return target


def entries_of(archive: Path) -> dict[str, bytes]:
    """The file entries of a zip (folders left out), by name: to rewrite one reproducibly."""
    with zipfile.ZipFile(archive) as source:
        return {i.filename: source.read(i) for i in source.infolist() if not i.is_dir()}
