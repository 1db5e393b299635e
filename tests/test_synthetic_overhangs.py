"""``SceneOptions.overhangs_per_100m``: a tighter scene whose walkers pass under awnings."""

from __future__ import annotations

import numpy as np

from and_dataset.synthetic import SceneOptions, SynthOptions, WalkOptions, build_world


def test_walkers_pass_under_the_overhangs_and_default_scenes_have_none():
    plain = build_world(SynthOptions(seed=5, duration_s=20.0))
    assert "overhang" not in plain.scene.box_kinds
    scene = SceneOptions(overhangs_per_100m=10.0)
    world = build_world(
        SynthOptions(seed=5, duration_s=20.0, scene=scene, walker=WalkOptions(eye_height_m=1.8))
    )
    b, kinds = world.scene.boxes, np.array(world.scene.box_kinds)
    over = kinds == "overhang"
    assert over.sum() == round(10.0 * scene.length_m / 100.0)
    assert np.all((b.lo[over, 2] >= 1.9) & (b.lo[over, 2] <= 2.1))
    head = world.frame_world_T_device[:, :3, 3]
    gaps = []  # the walker passes under them (they are no obstacle), never through
    for lo, hi in zip(b.lo[over], b.hi[over], strict=True):
        inside = np.all((head[:, :2] >= lo[:2]) & (head[:, :2] <= hi[:2]), axis=1)
        gaps.append(lo[2] - head[inside, 2])
    gaps = np.concatenate(gaps)
    assert len(gaps) > 0 and 0.0 < gaps.min() and gaps.max() < 0.5
