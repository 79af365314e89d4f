"""What needs the emulators: the emulated session and the benches."""
