"""cattraj/models."""
