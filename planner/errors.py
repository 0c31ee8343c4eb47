"""Errors of the planner (which imports nothing else of seeker).

::

    PlanningError (ValueError)   a planning request is invalid: names the value and the fix
    └── InfeasibleError          valid values, but no profile exists (e.g. vmax too low to
                                 reach the end, a path the bounds cannot follow)
"""

from __future__ import annotations


class PlanningError(ValueError):
    """A planning request is invalid; the message names the value and the fix."""


class InfeasibleError(PlanningError):
    """The request is well-formed but no profile satisfies it."""
