"""Gaussian-mixture mathematics: mixtures, divergences, the GM-PHD filter, metrics."""
