"""Where compiled kernels live, and the checks that keep that place safe to load from.

numba keeps machine code beside the module it compiles (``__pycache__``): the package's
own kernels (`cofc_drake.kernels.qp`, `cofc_drake.kernels.multibody`) beside the package,
the per-plant modules of `cofc_drake.kernels.compiler` in the user's cache directory.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import stat

CACHE_ENV = "COFC_DRAKE_CACHE"
"""Environment variable naming the cache directory (default ~/.cache/cofc-drake)."""
PACKAGE_CACHE = pathlib.Path(__file__).parent / "__pycache__"
"""Where numba keeps the package's own kernels (`cofc_drake.kernels.qp`, `cofc_drake.kernels.multibody`)."""


def cache_directory() -> pathlib.Path:
    """Where compiled modules live: $COFC_DRAKE_CACHE/compiled or ~/.cache/cofc-drake/compiled."""
    root = os.environ.get(CACHE_ENV) or pathlib.Path.home() / ".cache" / "cofc-drake"
    return pathlib.Path(root) / "compiled"


def require_private(directory: pathlib.Path) -> None:
    """PermissionError unless `directory` and what numba keeps in it (``__pycache__``) are
    owned by this user and writable by no one else.

    numba reads its cache index with pickle, and the compiled modules are Python source
    that is imported: whoever can write there can run code as the user who loads them.
    """
    for path in (directory, directory / "__pycache__"):
        try:
            status = path.lstat()
        except FileNotFoundError:
            continue
        problem = None
        if stat.S_ISLNK(status.st_mode) or not stat.S_ISDIR(status.st_mode):
            problem = "is not a plain directory"
        elif status.st_uid != os.getuid():
            problem = f"belongs to user id {status.st_uid}, not to this user ({os.getuid()})"
        elif status.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
            problem = f"is writable by others (mode {stat.S_IMODE(status.st_mode):o})"
        if problem:
            raise PermissionError(
                f"refusing the compiled-kernel cache {path}: it {problem}, and a file planted there "
                f"would run as you (numba's cache is read with pickle); `chmod go-w {path}`, or set "
                f"{CACHE_ENV} to a directory of your own")


@contextlib.contextmanager
def interrupted_writes_removed(*directories: pathlib.Path):
    """Removes the temporary files numba leaves in `directories` when a compile is
    interrupted (its writer cleans up after an Exception, not after a KeyboardInterrupt);
    only files that appeared while the block ran are touched."""
    def temporaries():
        return {path for directory in directories if directory.is_dir() for path in directory.glob("*.tmp.*")}

    before = temporaries()
    try:
        yield
    except BaseException:
        for path in temporaries() - before:
            path.unlink(missing_ok=True)
        raise
