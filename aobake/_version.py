"""The installed version, the one thing every output records about the code that made it."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("aobake")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"
