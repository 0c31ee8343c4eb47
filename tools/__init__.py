"""seeker: tools layer."""
