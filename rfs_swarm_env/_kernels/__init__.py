"""Numba kernels: linear algebra, pair overlaps, the fused GM-PHD scan, divergence terms, MPC."""
