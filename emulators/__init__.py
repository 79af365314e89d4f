"""Emulated hardware: the ESP32 encoder board (`encoder_board`) and the PX4-compatible drone (`px4`, `hil`) on
the physics of chapters 3 and 4.1 (`physics`)."""
