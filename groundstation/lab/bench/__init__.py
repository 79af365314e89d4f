"""Benchmarks that print figures (link throughput now; the chapter-5 collision benchmark later)."""
