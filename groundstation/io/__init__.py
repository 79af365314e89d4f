"""The shell around the core: one outside system per module."""
