"""Peer DEM codes (LIGGGHTS, Yade) running the same benchmark scenes, for side-by-side ratios."""
