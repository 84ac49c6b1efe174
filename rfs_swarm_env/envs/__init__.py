"""Adapters over the one simulator: Gymnasium, PettingZoo, SB3 and RLlib."""
