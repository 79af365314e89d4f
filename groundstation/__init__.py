"""Tombo ground station: encoder link, collision detection, reactions and the PX4 bridge."""

__version__ = "0.1.0"
