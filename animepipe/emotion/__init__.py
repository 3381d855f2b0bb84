"""Emotion: the RBF maps between emotion spaces and the SVM classifier on audio."""
