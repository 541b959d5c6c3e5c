"""The installed distribution's version."""

from importlib import metadata

try:
    __version__ = metadata.version("cofc-drake")
except metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"
