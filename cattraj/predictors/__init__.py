"""cattraj/predictors."""
