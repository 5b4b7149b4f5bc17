"""The errors spatialgen raises on purpose, and the exit status each maps to.

    SpatialgenError
      |-- UserError           exit 2: bad input (a flag, a spec, a path, a profile);
      |                       the message says what is wrong and what to do, in one line
      '-- VerificationError   exit 1: a generated kernel or schedule disagrees with its
                              independent reference; the message names the kernel, the
                              target, the form, the worst error and the input

Anything else that escapes is a bug in spatialgen, not in the user's input.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_VERIFICATION = 1
EXIT_USER = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports Ctrl-C


class SpatialgenError(Exception):
    """Base of the errors spatialgen raises on purpose."""

    exit_status = EXIT_USER


class UserError(SpatialgenError):
    """Bad input; the message says what is wrong and what to do."""

    exit_status = EXIT_USER


class VerificationError(SpatialgenError):
    """A generated kernel or schedule disagrees with its independent reference."""

    exit_status = EXIT_VERIFICATION
