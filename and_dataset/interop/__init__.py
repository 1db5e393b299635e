"""Interop: other tools on AND data (LeRobot export, Rerun views, remote shard roots)."""
