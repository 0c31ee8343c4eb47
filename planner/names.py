"""The names of the search policies, without the planner's numerics (numpy): what a command
line offers before anything is planned.

:class:`Policy` is the paper's three closed-form policies (:mod:`planner.policies` plans
them); :data:`RADIUS_OPTIMAL` is the numerical optimizer's optimum for the finite sensing
radius and the Ruckig return (issue 7 item 5; :mod:`planner.solve`).
"""

from __future__ import annotations

from enum import StrEnum


class Policy(StrEnum):
    OPTIMAL = "optimal"
    BANG_BANG = "bang-bang"
    CERTAINTY_EQUIVALENCE = "certainty-equivalence"


#: the planner's optimum for the sensing radius and the Ruckig return
RADIUS_OPTIMAL = "radius-optimal"
#: every policy a trial, a campaign or ``seeker plan`` takes
POLICY_NAMES: tuple[str, ...] = (*(p.value for p in Policy), RADIUS_OPTIMAL)
