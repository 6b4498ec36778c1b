"""Figures and animations, drawn from results only (ARCHITECTURE.md)."""
