"""Benchmarks, peer runners (LIGGGHTS, Yade) and verification cases: the only layer besides cli that may import scenes and calibration."""
