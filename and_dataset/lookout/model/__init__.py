"""The LookOut network (paper section 3): configuration, image backbones, unprojection,
BEV net, pose head, losses and the EgoCast-style baseline."""
