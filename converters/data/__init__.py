"""Data files shipped with the converters (the nuScenes split lists)."""
