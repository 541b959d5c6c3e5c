"""cofc-drake: constrained optimal feedback control (the paper's CI and CII) as Drake systems."""

from importlib import metadata

try:
    __version__ = metadata.version("cofc-drake")
except metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"
