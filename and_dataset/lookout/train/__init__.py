"""Training LookOut: configuration files, data, optimiser, run folders, the trainer, the
feature cache and the synthetic end-to-end pipeline behind ``and-train demo``."""
