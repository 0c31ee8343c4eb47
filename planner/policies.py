"""The paper's three closed-form search policies, scaled to an interval L [m] and a bound A [m/s²].

Normalised (L = 1, A = 1, a = 1 + √2); positions scale with L, times with √(L/A), speeds
with √(A·L), accelerations with A:

- ``optimal`` (↑↷): accelerate at A until s = (3 − 2√2)·L (time (2 − √2)·√(L/A)), then
  decelerate at A/(2a) to rest exactly at L, at time (2 + √2)·√(L/A).
- ``bang-bang``: minimum-time crossing and stop: +A to L/2, −A to rest at L (time 2·√(L/A)).
- ``certainty-equivalence``: accelerate at A through the whole interval (speed √(2AL) at L,
  time √(2L/A)). A consumer must still end at rest, so its profile continues past the
  interval with the stop at −A: the runout, another L of path, ending at 2L at rest at time
  2·√(2L/A). A trial that finds its target earlier switches to the return and never uses
  the runout; the runout exists for the latest detection (a target at L).
"""

from __future__ import annotations

import math

from planner.errors import PlanningError
from planner.names import Policy
from planner.profiles import Profile, chain_segments

SQRT2 = math.sqrt(2.0)
#: return constant a = 1 + √2: the ideal return after passing the target at speed v takes a·v/A
RETURN_CONSTANT = 1.0 + SQRT2
#: switch position of the optimal policy as a fraction of L
OPTIMAL_SWITCH_FRACTION = 3.0 - 2.0 * SQRT2
#: expected cost J* of the optimal policy in units of √(L/A)
OPTIMAL_EXPECTED_TIME = 2.0 * (2.0 + SQRT2) / 3.0


def parse_policy(name: str) -> Policy:
    """The Policy called ``name``; PlanningError naming the choices otherwise."""
    try:
        return Policy(name)
    except ValueError:
        choices = ", ".join(p.value for p in Policy)
        raise PlanningError(f"unknown policy {name!r}; choose one of: {choices}") from None


def check_bounds(length_m: float, accel_mps2: float) -> None:
    """PlanningError unless L > 0 and A > 0 are finite."""
    if not (isinstance(length_m, int | float) and math.isfinite(length_m) and length_m > 0):
        raise PlanningError(
            f"length {length_m!r} m is not a positive finite length; pass e.g. --length 1.0"
        )
    if not (isinstance(accel_mps2, int | float) and math.isfinite(accel_mps2) and accel_mps2 > 0):
        raise PlanningError(
            f"acceleration bound {accel_mps2!r} m/s² is not a positive finite value; "
            "pass e.g. --accel 2.0"
        )


def plan(policy: Policy | str, length_m: float, accel_mps2: float) -> Profile:
    """Closed-form profile of ``policy`` over length_m [m] with the bound accel_mps2 [m/s²]."""
    pol = policy if isinstance(policy, Policy) else parse_policy(policy)
    check_bounds(length_m, accel_mps2)
    L, A = float(length_m), float(accel_mps2)
    tau = math.sqrt(L / A)  # time scale [s]
    if pol is Policy.OPTIMAL:
        t1 = (2.0 - SQRT2) * tau
        t2 = 2.0 * SQRT2 * tau
        segs = chain_segments((t1, t2), (A, -A / (2.0 * RETURN_CONSTANT)))
    elif pol is Policy.BANG_BANG:
        segs = chain_segments((tau, tau), (A, -A))
    else:
        t1 = SQRT2 * tau
        segs = chain_segments((t1, t1), (A, -A))
    return Profile(segs, pol.value, L, A)
