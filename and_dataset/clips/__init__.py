"""Stage 4, clips: frame timing and the segmentation of an ingested recording into dilated
clips (past + future frames, their poses in the clip's canonical frame)."""
