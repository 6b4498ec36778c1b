"""Stability of the sampled closed loop and gains tuned through the simulation."""
