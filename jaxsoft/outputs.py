"""Output folders checked before any work: writable, and no existing output overwritten."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def check_output_folder(folder, names=(), patterns=(), force=False):
    """Refuse, before any work, an output folder that cannot be written or that holds
    one of the outputs (`names`, or files matching the glob `patterns`) unless `force`.

    The folder is created if missing (with its parents); a probe file is written and removed.
    Raises `FileExistsError` (existing outputs) or `PermissionError` (not writable), with
    messages naming the folder. **Returns:** the folder as a `Path`.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise PermissionError(f"output folder {folder} is a file, not a folder")
    existing = [name for name in names if (folder / name).exists()]
    existing += sorted(p.name for pattern in patterns for p in folder.glob(pattern))
    if existing and not force:
        raise FileExistsError(f"{folder} already holds {', '.join(existing)} (use --force to overwrite)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".jaxsoft-write-test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as error:
        raise PermissionError(
            f"output folder {folder} cannot be written: {error.strerror or error}"
        ) from None
    return folder
