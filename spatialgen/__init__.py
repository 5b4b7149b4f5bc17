"""spatialgen: verified, costed kernels for rigid-body transforms (see README.md)."""

# The one place the version is written: pyproject reads it, and the generated package
# states it, so a build's output does not depend on how spatialgen was installed.
__version__ = "0.1.0"
