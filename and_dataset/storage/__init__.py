"""Where datasets live: local folders and remote roots (``s3://``, ``gs://``, ``http(s)://``)
read through one interface, and a small HTTP server for sharing a dataset folder."""
