"""Recording sources: each turns some input (VRS + MPS, a frame folder + MPS) into a ``Recording``."""
