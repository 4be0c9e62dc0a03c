"""cattraj/losses."""
