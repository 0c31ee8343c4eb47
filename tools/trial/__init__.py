"""seeker tools: one trial end to end (runner, raster trial, in-process twin)."""
