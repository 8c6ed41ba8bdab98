"""Exceptions shared by every layer.

All user-facing failures (bad configuration, bad files, bad arrays) raise a subclass of
:class:`TwinError`; the command line turns it into a one-line message and exit status 2,
so a caller never sees a traceback for bad input.
"""


class TwinError(ValueError):
    """Bad input detected by bearing-twin (configuration, file, array or argument)."""


class ConfigError(TwinError):
    """An invalid bearing configuration."""


class StabilityError(TwinError):
    """An integrator step outside the RK4 stability region, or a run that diverged."""
