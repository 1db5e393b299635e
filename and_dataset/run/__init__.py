"""Running the stages over many recordings: executors (local processes, Ray) and the
``and-build demo`` pipeline."""
