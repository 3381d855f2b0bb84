"""Cleaning raw captures (paper section 3.2): label swaps, spikes, rigid head motion, gaps, noise.

- :mod:`.swaps`: label-swap detection and repair between neighbouring markers.
- :mod:`.filter`: spike detection and the zero-phase low-pass.
- :mod:`.rigid`: the robust per-frame rigid head fit and the canonical head frame.
- :mod:`.gaps`: spline and low-rank (PPCA) gap filling.
- :mod:`.pipeline`: :func:`clean_track`, the order of the steps.
- :mod:`.qc`: QC rows, the QC table and plot.
- :mod:`.job`: one clean job (ingest, clean, write), used by the CLI.
"""

from animepipe.capture.clean.pipeline import CleanParams, CleanReport, clean_track

__all__ = ["CleanParams", "CleanReport", "clean_track"]
