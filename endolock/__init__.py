"""endolock: real-time target lock and pose feedback for robotised flexible endoscopes."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("endolock")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
