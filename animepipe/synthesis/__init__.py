"""Synthesis from new speech: graph search, time-warping, blending, smoothing, lip refinement."""
