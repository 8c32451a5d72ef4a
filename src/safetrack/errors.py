"""The package's exceptions. Anything derived from :class:`InputError` is the user's to fix
(the command line prints it on one line and exits with status 2); anything else is a bug."""


class SafetrackError(Exception):
    """Base class of every error safetrack raises on purpose."""


class InputError(SafetrackError, ValueError):
    """Bad input: a file, a field or a request that cannot be honoured. The message names
    the field, e.g. ``robots.cov: must be symmetric positive definite``."""


class PlanningError(InputError):
    """A planner cannot take this problem (too large an exhaustive search, a missing extra)."""
