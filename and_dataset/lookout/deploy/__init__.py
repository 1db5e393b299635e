"""A trained LookOut model used: the streaming predictor, evaluation methods made from a
model or a run folder, ``and-train predict``'s CSV and humanoid commands."""
