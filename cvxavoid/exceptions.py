"""Exception tree of cvxavoid.

Every error the toolkit raises on purpose derives from :class:`CvxAvoidError`:

- :class:`ScenarioError` -- the encounter description is invalid; names the field and the reason.
- :class:`ProblemError` -- a valid scenario cannot be turned into the requested problem
  (for example a mesh option that does not fit the horizon).
- :class:`SolverError` -- the numerical solver failed (its status is kept).

:class:`FallbackWarning` (a warning, not an error) says that an accelerator of the default
install (numba, CasADi) is missing and a slower path gives the answer instead.

An infeasible encounter is *not* an exception: it is a result with status ``infeasible``.
"""

from __future__ import annotations

__all__ = ["CvxAvoidError", "ScenarioError", "ProblemError", "SolverError", "FallbackWarning"]


class CvxAvoidError(Exception):
    """Base class of all cvxavoid errors."""


class ScenarioError(CvxAvoidError, ValueError):
    """Invalid scenario input.

    Parameters
    ----------
    field : str
        Dotted path of the offending field, e.g. ``"intruders[1].velocity"``.
    reason : str
        Why the value is rejected.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class ProblemError(CvxAvoidError, ValueError):
    """A valid scenario that cannot be transcribed as requested."""


class SolverError(CvxAvoidError, RuntimeError):
    """The numerical solver failed.

    Parameters
    ----------
    message : str
        What happened.
    status : str, optional
        The solver's own status string.
    """

    def __init__(self, message: str, status: str | None = None) -> None:
        self.status = status
        super().__init__(message if status is None else f"{message} (status: {status})")


class FallbackWarning(UserWarning):
    """A dependency of the default install is missing: a slower path is used (same answer).

    Issued once per process and reason; the message says what is slower and how to install
    the missing package.
    """
