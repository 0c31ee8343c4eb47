"""seeker tools: campaigns (spec, planning, execution, summaries, store)."""
