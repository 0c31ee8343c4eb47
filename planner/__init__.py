"""seeker: planner layer — the search profile, its cost, and the paths it runs along.

Imports nothing else of seeker (and no Pinocchio): arm-dependent limits come in as a
callable v_max(s). One concept per module:

- :mod:`planner.profiles`   Segment, Profile: constant-acceleration segment stream; 1 kHz sample()
- :mod:`planner.policies`   Policy, plan(): the paper's closed forms (optimal, bang-bang, CE)
- :mod:`planner.returns`    IdealReturn, RuckigReturn, ReturnStreamer (online Ruckig return)
- :mod:`planner.cost`       expected_time_s(), total_time_s(), total_times_s()
- :mod:`planner.density`    Density, uniform(), load_csv()
- :mod:`planner.optimizer`  optimize(), Grid: dynamic programming over (s, v²)
- :mod:`planner.runout`     runout_m(): path needed past the interval
- :mod:`planner.solve`      solve(), Solver: closed form where optimal, the optimizer elsewhere
- :mod:`planner.paths`      Path, LinePath, fillet_polyline(), raster()/RasterPath,
                            speed_limit_mps() (curvature limit)
- :mod:`planner.path_returns` StraightReturn, PathReturn (along the path or straight across),
                            StraightStreamer (online two-axis return)
- :mod:`planner.path_plan`  plan_path(): optimum on a path and the naive baseline
- :mod:`planner.errors`     PlanningError, InfeasibleError
"""
