"""seeker tools: Foxglove (channel schemas, layout, 3D scene, arm frames, live server)."""
