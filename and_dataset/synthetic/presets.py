"""Named sets of synthetic-street options (``and-build synth --preset NAME``).

``sight``: a street where what the walker sees decides where it goes. People walk its own
lanes end to end both ways (head-on meetings, people ahead and behind), cross 2.5-4 m in
front of it at most of its passes, and stroll and stand around it. The walker sees them
late (0.7 s ahead) and passes them 0.6 m wide or stops for them; the people step aside for
it too (0.3 m between the bodies), as pedestrians do. So the ground truth keeps clear of
people while pose-only extrapolation, which reacts to nothing, walks into them. Planters in
the lanes and awnings at head height (undersides 1.9-2.1 m) on a 6 m walkway make the
static encounters: 3 awnings per 100 m, because the walker stands under them while it waits
for people, and 6 put the ground truth's Col_stt at 77 against the real data's 88. Stops at
the kerbs and the U-turns at the end walls are cued by what is ahead. Measured numbers:
docs/experiments.md."""

from __future__ import annotations

from and_dataset.synthetic.options import SynthError, SynthOptions, replace

PRESETS: dict[str, dict[str, object]] = {
    "sight": {
        "scene__walkway_width_m": 6.0,
        "scene__planters_per_100m": 12.0,
        "scene__overhangs_per_100m": 3.0,
        "scene__crowd_per_100m2": 4.0,
        "scene__lane_walkers_per_100m": 100.0,
        "scene__timed_crossers": 1.0,
        "scene__give_way_m": 0.3,
        "walker__personal_space_m": 0.3,
        "walker__pass_gap_m": 0.6,
        "walker__lookahead_s": 0.7,
    },
}

# The sight street on the junctions layout (synthetic.junctions): a test family only.
PRESETS["sight-junctions"] = {**PRESETS["sight"], "scene__layout": "junctions"}

# ``human``: a walker calibrated against people, on training streets only (seeds 101-106,
# bench/walker_calibration.py; docs/experiments.md, "Walking like people"): people walk
# its lanes (5 per 100 m), a few cross its path or stroll and stand about; it sees them
# 3 s ahead and side-steps them early and gently (0.35 m/s sideways at most), keeping
# 0.6 m of personal space; its glances go to the nearest person in view ahead and follow
# them (1.5-3 s, half the way to them); the head's wander and its rotation with each step
# are those of a steadier head than the defaults'; a 160 m street, so the U-turns at its
# end walls come about every two minutes. It does not stop to look at the kerbs: the
# look-arounds put Const_Vel 25 % above the real data's on translation.
PRESETS["human"] = {
    "scene__length_m": 160.0,
    "scene__walkway_width_m": 6.0,
    "scene__planters_per_100m": 6.0,
    "scene__overhangs_per_100m": 3.0,
    "scene__crowd_per_100m2": 0.25,
    "scene__lane_walkers_per_100m": 5.0,
    "scene__timed_crossers": 0.2,
    "scene__give_way_m": 0.3,
    "walker__personal_space_m": 0.6,
    "walker__lookahead_s": 3.0,
    "walker__lateral_speed_mps": 0.35,
    "walker__lateral_accel_mps2": 0.7,
    "walker__look_before_crossing": False,
    "walker__glance_at": "people",
    "walker__glance_every_s": 4.0,
    "walker__glance_min_s": 1.5,
    "walker__glance_max_s": 3.0,
    "walker__gaze_share": 0.5,
    "walker__gait_head_scale": 0.5,
}
# The human walker on the junctions layout: the test family of the results bench.
PRESETS["human-junctions"] = {**PRESETS["human"], "scene__layout": "junctions"}
# The human walker on the corners layout: side streets and fences in the training family's
# look, so the results bench trains on turns without showing its test family.
PRESETS["human-corners"] = {**PRESETS["human"], "scene__layout": "corners"}

# The range the sight preset's ground truth Col_dyn_k (%, exact people, distance variant)
# keeps: from the paper's real-data GT (97.7 / 93.0 / 85.1) up to 100. Measured from the
# world alone on six 90 s streets (seeds 31-36): GT 95.3-99.0 on Col_dyn_avg, Const_Vel
# 5.6-9.5 points below it (docs/experiments.md); with 3 awnings per 100 m, through
# `and-train eval` on the same streets: GT 97.3-100 on Col_dyn_avg, Const_Vel 4.3-11.5 below.
SIGHT_GT_COL_DYN = {15: (97.7, 100.0), 25: (93.0, 100.0), 35: (85.1, 100.0)}


def with_preset(opts: SynthOptions, name: str | None) -> SynthOptions:
    """``opts`` with preset ``name``'s values (None: unchanged); an unknown name raises
    ``SynthError`` listing the known ones."""
    if name is None:
        return opts
    if name not in PRESETS:
        raise SynthError(f"unknown synthetic preset {name!r} (known: {', '.join(PRESETS)})")
    return replace(opts, **PRESETS[name])
