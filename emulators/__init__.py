"""Emulated hardware: the encoder board (and, later, the PX4-compatible drone)."""
