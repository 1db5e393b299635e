"""The reference LookOut model (paper §3), its losses, trainer and feature cache."""
