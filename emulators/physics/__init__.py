"""Emulated flight physics: vehicle, motors, chapter-3 control, chapter-4.1 propeller, world, parameters."""
