"""seeker: drivers layer."""
