"""Capture: the demo simulator, ingest of C3D + WAV + session sheets, cleaning, video tracking."""
