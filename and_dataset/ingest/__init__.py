"""Stage 2, ingest: one recording (a VRS + MPS pair, a frame folder or an on-device VRS) to an
ingested folder of undistorted, posed frames, its point cloud and a manifest."""
