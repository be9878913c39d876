"""Exceptions with messages meant for people.

Every error that bad input can cause is raised as a :class:`JaxmecError`
subclass *before* anything is traced by JAX, with a message that names the
file and/or field and says what was expected. The CLI turns these into a
one-line ``jaxmec: error: ...`` message and exit status 2.
"""


class JaxmecError(Exception):
    """Base class of all errors jaxmec raises on purpose."""


class ConfigError(JaxmecError, ValueError):
    """An invalid configuration value (names the field and what was expected)."""


class TraceError(JaxmecError, ValueError):
    """A missing, malformed or inconsistent trace / network / route file."""


class SumoError(JaxmecError, RuntimeError):
    """A SUMO tool (netgenerate, netconvert, randomTrips, libsumo) failed."""


class StorageError(JaxmecError, OSError):
    """A write the storage refused (no space, a quota, a read-only or unwritable folder); names the path."""


class TrainingError(JaxmecError, RuntimeError):
    """Training went wrong at run time (e.g. a non-finite loss); names the update."""


def first_line(exc: BaseException, n: int = 300) -> str:
    """``Type: first line of the message`` of an exception, at most ``n`` characters (for one-line errors)."""
    text = str(exc).strip().splitlines()
    msg = f"{type(exc).__name__}: {text[0] if text else ''}"
    return msg if len(msg) <= n else msg[: n - 3] + "..."
