"""spatialgen: verified, costed kernels for rigid-body transforms (see README.md)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("spatialgen")
except PackageNotFoundError:  # run from a checkout that is not installed
    __version__ = "0+unknown"
