"""seeker tools: reports (a campaign's figures and table, raster figures, one trial)."""
