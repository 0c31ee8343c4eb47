"""seeker: control layer."""
