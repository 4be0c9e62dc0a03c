"""cattraj/metrics."""
