"""Recording sources: each turns some input (VRS + MPS, frame folder + MPS) into a Recording."""
