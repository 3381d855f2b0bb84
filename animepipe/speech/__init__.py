"""Speech: phoneme alignment and recognition, prosody (RASTA-PLP), text normalisation, espeak-ng."""
