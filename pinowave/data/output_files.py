"""Output files that only ever exist complete: path checks, free space, fsync, one-line write errors.

Every command that writes a file (the wave store, a forecast, a reconstruction) checks its
path before any work (:func:`check_output_path`), writes to ``PATH`` + :data:`PART_SUFFIX`,
fsyncs and renames; a failed write is reported by :func:`write_failure` as one line with
the free space left.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import h5py

from pinowave.data.layout import StoreError
from pinowave.errors import first_line

PART_SUFFIX = ".part"


def close_quietly(file: h5py.File) -> None:
    try:
        file.close()
    except Exception:  # noqa: BLE001 - an earlier error is the one to report
        pass


def fsync(path: Path) -> None:
    """Flush a file (or a folder's entry list) to the disk before a rename is relied on."""
    try:
        descriptor = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(descriptor)
    except OSError:
        pass  # some file systems cannot fsync a folder
    finally:
        os.close(descriptor)


def free_bytes(folder: Path) -> int:
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return -1


def disk_size(n_bytes: float) -> str:
    """A byte count as people read it on a disk: 512 B, 88 kB, 17 MB, 4.2 GB (binary units)."""
    for unit, scale in (("GB", 2**30), ("MB", 2**20), ("kB", 2**10)):
        if n_bytes >= scale:
            value = n_bytes / scale
            return f"{value:.1f} {unit}" if value < 10 else f"{value:.0f} {unit}"
    return f"{n_bytes:.0f} B"


def io_reason(error: BaseException) -> str:
    """The first line of an I/O error's message (HDF5's run over several)."""
    return first_line(error)


def write_failure(path: Path, action: str, error: BaseException, then: str) -> StoreError:
    """The one-line error of a failed write: what failed and why, the free space left in the
    file's folder (a full disk is the usual cause), and what happens now (``then``)."""
    path = Path(path)
    free = free_bytes(path.parent)
    space = f"; {path.parent} has {disk_size(free)} free" if free >= 0 else ""
    return StoreError(f"{path}: {action} failed ({io_reason(error)}){space}; {then}")


def check_output_path(path: Path, *, overwrite: bool) -> None:
    """StoreError unless ``path`` can become a new output file: not a folder, not existing
    (unless ``overwrite``), below a writable folder (missing folders are created later).

    Every writer calls it before any work is done, so a bad path costs nothing.
    """
    path = Path(path)
    if path.is_dir():
        raise StoreError(f"{path}: is a folder, expected a file path")
    if path.exists() and not overwrite:
        raise StoreError(f"{path}: already exists; pass --overwrite (overwrite=True) to replace it")
    check_output_folder(path.parent, str(path))


def check_output_folder(folder: Path, label: str) -> None:
    """StoreError (message starting with ``label``) unless ``folder`` is, or can be created
    as, a writable folder: its nearest existing ancestor must be a writable folder."""
    folder = Path(folder)
    existing = next((p for p in (folder, *folder.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        raise StoreError(f"{label}: {existing} is a file, not a folder")
    if existing is None:
        return
    try:  # a real probe: os.access says yes to root even on /proc or a read-only mount
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as error:
        raise StoreError(f"{label}: folder {existing} is not writable ({error.strerror or error})") from None
