"""Output files written safely: through a temporary file in the same directory and a rename.

A reader never sees half a file, an interrupted job leaves the previous file whole, and a
symlink at the target is replaced rather than followed (so a planted link cannot make a
job overwrite another file). A file that grows line by line (a sweep's records) is opened
by `open_for_appending`, which refuses a symlink instead. Every OSError names the path it
concerns.

`read_arrays` reads the NumPy archives the project writes (solutions, plan cache entries)
without trusting them: every member's size is taken from its header before any array is
allocated, so a small file cannot claim terabytes.
"""

from __future__ import annotations

import io
import math
import os
import pathlib
import tempfile
import zipfile

import numpy as np
from numpy.lib import format as npy_format


def write_text_atomically(path, text: str) -> pathlib.Path:
    """Writes `text` to `path` through a fresh temporary file in the same directory and a
    rename: a reader never sees half a file, and an existing symlink at `path` is replaced,
    not followed. OSError names the path."""
    return write_bytes_atomically(path, text.encode())


def open_for_appending(path):
    """`path` opened for appending text (created 0644 if missing), never through a symlink:
    a link there, dangling or not, is an OSError naming the path, and nothing is written."""
    path = pathlib.Path(path)
    try:
        descriptor = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    except OSError as error:
        if path.is_symlink():
            raise OSError(f"cannot append to {path}: it is a symbolic link (to {os.readlink(path)}), "
                          "which cofc-drake does not write through; remove it") from error
        raise OSError(f"cannot append to {path}: {error.strerror or error}") from error
    return os.fdopen(descriptor, "a")


def save_figure(figure, path, *, dpi: int = 110) -> pathlib.Path:
    """Saves a matplotlib figure as PNG the way `write_text_atomically` writes text."""
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=dpi)
    return write_bytes_atomically(path, buffer.getvalue())


def write_bytes_atomically(path, data: bytes) -> pathlib.Path:
    """`write_text_atomically` for bytes."""
    path = pathlib.Path(path)
    try:
        descriptor, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            os.fchmod(descriptor, 0o644)  # mkstemp's 0600 would hide results from other users
            with os.fdopen(descriptor, "wb") as stream:
                stream.write(data)
            os.replace(temporary, path)
        except BaseException:
            pathlib.Path(temporary).unlink(missing_ok=True)
            raise
    except OSError as error:
        raise OSError(f"cannot write {path}: {error.strerror or error}") from error
    return path


def read_arrays(path, *, limit_bytes: int, kind: str = "archive") -> dict[str, np.ndarray]:
    """The arrays of the ``.npz`` archive at `path`, by name.

    Each member's shape and dtype are read from its ``.npy`` header first: an object
    array (which only pickle could load) or a total above `limit_bytes` is refused before
    anything is allocated.

    Args:
        path: The archive.
        limit_bytes: The most its arrays may take together once loaded.
        kind: What the file should be, for the error message ("solution file", ...).

    Raises:
        ValueError: naming `path`, for a file that is not such an archive, a member that is
            not a plain array, or one whose header claims more than `limit_bytes`.
    """
    path = pathlib.Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            claimed = 0
            for info in archive.infolist():
                with archive.open(info) as member:
                    version = npy_format.read_magic(member)
                    read_header = (npy_format.read_array_header_1_0 if version == (1, 0)
                                   else npy_format.read_array_header_2_0)
                    shape, _, dtype = read_header(member)
                if dtype.hasobject:
                    raise ValueError(f"member {info.filename!r} holds Python objects")
                claimed += math.prod(shape) * dtype.itemsize
                if claimed > limit_bytes:
                    raise ValueError(f"member {info.filename!r} claims shape {shape} of {dtype}: "
                                     f"the archive would inflate to {claimed / 2**20:.0f} MiB, above "
                                     f"the {limit_bytes / 2**20:.0f} MiB such a file may hold")
        with np.load(path, allow_pickle=False) as data:
            return {name: np.array(data[name]) for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zipfile.LargeZipFile, MemoryError) as error:
        raise ValueError(f"{path} is not a readable cofc-drake {kind}: {error}") from error
