"""seeker: planner layer."""
