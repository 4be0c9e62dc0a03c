"""converters/synth."""
