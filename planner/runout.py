"""Runout: the path a policy needs past the end of its search interval.

The runout of a profile is the larger of (a) how far past L the profile itself comes to
rest (certainty equivalence: another L, braking at A from √(2AL)) and (b) how far past L
the return overshoots after the latest possible detection, the worst over all detection
instants of the search (the return brakes from the speed at detection, so a fast pass
near the end overshoots most). A trial on a path of length P can run the profile only when
L + runout <= P.
"""

from __future__ import annotations

import numpy as np

from planner.cost import check_radius
from planner.profiles import Profile
from planner.returns import IdealReturn, ReturnModel

#: detection instants sampled over the search (plus every segment boundary)
DEFAULT_SAMPLES = 401


def runout_m(
    profile: Profile,
    return_model: ReturnModel | None = None,
    sensor_radius_m: float = 0.0,
    samples: int = DEFAULT_SAMPLES,
) -> float:
    """Distance [m] past ``profile.length_m`` needed by the profile and by any return (>= 0)."""
    ret = return_model if return_model is not None else IdealReturn(profile.accel_mps2)
    L = profile.length_m
    r = check_radius(sensor_radius_m, L)
    t_end = profile.time_at_position(L - r)
    times = np.unique(
        np.concatenate(
            (
                np.linspace(0.0, t_end, samples),
                profile.t_starts_s[profile.t_starts_s <= t_end],
                [t_end],
            )
        )
    )
    s, v, a = profile.states_at(times)
    furthest = profile.end_position_m
    for sk, vk, ak in zip(s.tolist(), v.tolist(), a.tolist(), strict=True):
        furthest = max(furthest, ret.max_position_m(sk, vk, ak, min(sk + r, L)))
    return max(furthest - L, 0.0)
