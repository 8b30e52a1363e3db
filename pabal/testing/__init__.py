"""Harnesses for tests and benchmarks: scripted drivers and tiny configs."""
