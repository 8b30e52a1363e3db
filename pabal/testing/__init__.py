"""Harnesses for tests and benchmarks: scripted drivers, tiny configs, damaged checkpoints."""
