"""seeker: sim layer."""
