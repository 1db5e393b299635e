"""The junctions street family: side streets the walker turns into where a fence closes the
main walkway, fence and side street seen before it turns; people on every walkway, none
through a fence; the straight family unchanged; the corners family, the same walkways in the
training look."""

from __future__ import annotations

import dataclasses
import hashlib
import json

import numpy as np
import pytest
from click.testing import CliRunner

from and_cli.build import main as and_build
from and_dataset.lookout.train.pipeline import Location, SynthDatasetConfig, build_synthetic_dataset
from and_dataset.synthetic import SceneOptions, SynthOptions, build_world, crowd, replace, street
from and_dataset.synthetic import walker as walker_mod
from and_dataset.synthetic.junctions import closures, fence_xs
from and_dataset.synthetic.labels import (
    FACADE_CLASS,
    GROUND,
    SKY,
    pinhole_rays,
    render_labelled,
    upright_world_T_cameras,
)
from and_dataset.synthetic.presets import with_preset
from and_dataset.synthetic.primitives import people_state, primitives_at
from and_dataset.synthetic.raycast import cast_culled
from and_dataset.synthetic.scene import FACADE, Boxes

SIZE, FOCAL = 64, 18.75  # the pipeline's stored frames: 150 px focal at 512, scaled


@pytest.fixture(scope="module")
def world():
    opts = with_preset(SynthOptions(seed=7, duration_s=60.0), "sight-junctions")
    return build_world(opts)


def _turns_into_side_streets(world) -> list[tuple[int, float]]:
    """(side street, time the turn begins) for each time the walker enters a side street
    from the main walkway, found from its walk: the first time its body is 1 m past the
    main walkway's building line inside the street, back to the last time before that
    its heading was within 10 degrees of the main walkway's axis."""
    scene, walk = world.scene, world.walk
    hw = scene.half_width
    x, y = walk.body_xy.T
    along_main = np.abs(np.sin(walk.body_heading)) < np.sin(np.radians(10.0))
    out = []
    for k in range(1, len(scene.streets)):
        c, side = scene.streets[k, 0], scene.streets[k, 3]
        inside = (side * y > hw + 1.0) & (np.abs(x - c) < hw)
        entered = np.flatnonzero(inside[1:] & ~inside[:-1]) + 1
        for i in entered:
            if side * y[max(i - 100, 0)] > hw:  # came back out of this street: not a turn in
                continue
            begin = np.flatnonzero(along_main[:i])
            if len(begin):
                out.append((k, float(walk.sim_t_s[begin[-1]])))
    return sorted(out, key=lambda kt: kt[1])


def _frame_at(world, t_s: float) -> int:
    """The last frame at or before walk time ``t_s``."""
    return int(np.flatnonzero(world.walk_time(world.frame_t_ns) <= t_s + 1e-9)[-1])


def _in_side_street(scene, k: int, xyz: np.ndarray) -> np.ndarray:
    """Whether points lie in side street ``k`` beyond the main walkway's building line."""
    hw = scene.half_width
    c, side = scene.streets[k, 0], scene.streets[k, 3]
    return (side * xyz[:, 1] > hw + 0.3) & (np.abs(xyz[:, 0] - c) <= hw + 0.01)


def test_the_walker_turns_into_side_streets_at_right_angles(world):
    turns = _turns_into_side_streets(world)
    assert len(turns) >= 1
    walk = world.walk
    for k, t0 in turns:
        i = int(round(t0 / 0.05))
        before = walk.body_heading[i]
        after = walk.body_heading[min(i + 80, len(walk.body_heading) - 1)]  # 4 s on
        turned = np.degrees(abs(np.angle(np.exp(1j * (after - before)))))
        assert 70.0 <= turned <= 110.0, (k, t0, turned)
        # and it then walks along the side street
        assert abs(np.sin(after)) > np.sin(np.radians(70.0)), (k, t0)


def _hits(world, t_s: float) -> np.ndarray:
    """Where the stored camera's rays at the frame before ``t_s`` end, cast against the
    scene as it is at that instant (people included); rays into the sky left out."""
    scene = world.scene
    f = _frame_at(world, t_s)
    t = float(world.walk_time(world.frame_t_ns[f]))
    prims = primitives_at(scene, people_state(scene.people, t))
    cam = upright_world_T_cameras(world)[f]
    d = cam[:3, :3] @ pinhole_rays(SIZE, FOCAL)
    depth, _ = cast_culled(prims, cam[:3, 3], d)
    return (cam[:3, 3] + (d * depth).T)[np.isfinite(depth)]


def _share_seen(world, k: int, t_s: float) -> float:
    """Share of the stored camera's rays at the frame before ``t_s`` that, cast against the
    scene as it is at that instant (people included), reach into side street ``k``."""
    return float(_in_side_street(world.scene, k, _hits(world, t_s)).mean())


@pytest.mark.parametrize("seed,duration_s", [(7, 60.0), (3, 90.0)])
def test_each_corner_is_in_view_a_second_before_the_turn_begins(world, seed, duration_s):
    """In the past frames up to 1 s before each turn begins, the side street's opening
    fills a good share of the view (seed 3: people hide it at 1 s, not at 2 s)."""
    if seed != 7:
        opts = with_preset(SynthOptions(seed=seed, duration_s=duration_s), "sight-junctions")
        world = build_world(opts)
    turns = _turns_into_side_streets(world)
    assert turns
    for k, t0 in turns:
        shares = [_share_seen(world, k, t0 - lead) for lead in np.arange(1.0, 2.51, 0.25)]
        assert max(shares) > 0.1, (seed, k, t0, shares)
        assert sum(v > 0.03 for v in shares) >= 2, (seed, k, t0, shares)


def test_the_rendered_frame_before_a_corner_shows_the_side_street(world):
    """The frame 1-2.5 s before a turn that shows most of the side street, against the same
    frame with the opening walled up: the pixels that change are many, see farther, and
    show the side street's ground and walls."""
    scene = world.scene
    k, t0 = _turns_into_side_streets(world)[0]
    leads = np.arange(1.0, 2.51, 0.25)
    lead = leads[np.argmax([_share_seen(world, k, t0 - v) for v in leads])]
    f = _frame_at(world, t0 - lead)
    cam = upright_world_T_cameras(world)[f]
    t = float(world.walk_time(world.frame_t_ns[f]))
    hw = scene.half_width
    c, side = scene.streets[k, 0], scene.streets[k, 3]
    y0, y1 = sorted((side * hw, side * (hw + 0.2)))
    b = scene.boxes
    walled = dataclasses.replace(
        scene,
        boxes=Boxes(
            lo=np.vstack([b.lo, [c - hw, y0, 0.0]]),
            hi=np.vstack([b.hi, [c + hw, y1, 20.0]]),
            material=np.append(b.material, FACADE),
            color=np.vstack([b.color, [0.9, 0.1, 0.1]]),
            seed=np.append(b.seed, 0),
        ),
        box_kinds=(*scene.box_kinds, "building"),
    )
    open_ = render_labelled(scene, cam, t, SIZE, FOCAL, supersample=1)
    shut = render_labelled(walled, cam, t, SIZE, FOCAL, supersample=1)
    changed = open_.depth != shut.depth
    assert changed.mean() > 0.03
    far = changed & (open_.label != SKY)  # the rest: sky over the side street
    gain = open_.depth[far] - shut.depth[far]
    assert gain.min() > -1e-3 and np.median(gain) > 1.0  # the walls only took depth away
    # the side street's paving and its walls, the rest people (measured at seed 7: 18 % of
    # the frame changed, 7.6 % of it ground, 81 % facade)
    shown = open_.label[changed]
    assert (shown == GROUND).mean() > 0.05
    assert np.isin(shown, (GROUND, FACADE_CLASS)).mean() > 0.8
    diff = np.abs(open_.image.astype(int) - shut.image.astype(int)).sum(-1)
    assert np.median(diff[changed]) > 60  # colour channels summed, 0-765


def _share_on_fence(world, t_s: float) -> float:
    """Share of the stored camera's rays at the frame before ``t_s`` that, cast against the
    scene as it is then (people included), end on a fence."""
    scene, hit = world.scene, _hits(world, t_s)
    fence = np.array([k == "fence" for k in scene.box_kinds])
    lo, hi = scene.boxes.lo[fence] - 0.01, scene.boxes.hi[fence] + 0.01
    on = ((hit[:, None, :] >= lo[None]) & (hit[:, None, :] <= hi[None])).all(-1).any(-1)
    return float(on.mean())


@pytest.mark.parametrize(
    "preset,seed",
    [("sight-junctions", s) for s in (7, 3, 35, 36)] + [("human-corners", s) for s in (45, 48)],
)
def test_every_turn_into_a_side_street_is_at_a_fence_seen_before_it(world, preset, seed):
    """The walker turns into a side street only where a fence closes the main walkway just
    past its mouth, in the direction it walks, and the fence is in view in every frame 1 to
    2.5 s before the turn begins (measured: 1.1 % to 4.4 % of the rays, seeds 7, 3, 35
    and 36 of both junction presets; the corners family's training streets too)."""
    if (preset, seed) != ("sight-junctions", 7):
        world = build_world(with_preset(SynthOptions(seed=seed, duration_s=90.0), preset))
    scene = world.scene
    fenced = closures(scene)
    turns = _turns_into_side_streets(world)
    assert turns
    for k, t0 in turns:
        heading = float(np.sign(np.cos(world.walk.body_heading[int(round(t0 / 0.05))])))
        assert fenced.get(heading) == scene.streets[k, 0], (seed, k, t0, fenced)
        shares = [_share_on_fence(world, t0 - lead) for lead in np.arange(1.0, 2.51, 0.25)]
        assert min(shares) > 0.01, (seed, k, t0, shares)


@pytest.mark.parametrize("seed", [35, 36])
def test_nobody_passes_a_fence_and_the_walker_leaves_each_side_street_away_from_it(seed):
    """On the results bench's test streets (the ``human`` walker, which gets out of a side
    street within 90 s; the ``sight`` one is slower)."""
    world = build_world(with_preset(SynthOptions(seed=seed, duration_s=90.0), "human-junctions"))
    scene = world.scene
    hw = scene.half_width
    xs = fence_xs(scene)
    assert 1 <= len(xs) <= 2
    t = np.arange(0.0, 90.0, 0.1)
    tracks = [(p.person_id, p.state(t)[0]) for p in scene.people]
    tracks.append(("walker", world.walk.body_xy))
    for who, xy in tracks:
        main = xy[np.abs(xy[:, 1]) < hw]
        for x in xs:
            assert len(np.unique(np.sign(main[:, 0] - x))) <= 1, (seed, who, x)
    # out of a side street: walking away from the fence of its junction
    fenced = closures(scene)
    walk = world.walk
    x, y = walk.body_xy.T
    left = np.flatnonzero((np.abs(y[1:]) < hw - 0.5) & (np.abs(y[:-1]) >= hw - 0.5)) + 1
    assert len(left) >= 1
    for i in left:
        j = min(i + 80, len(x) - 1)  # 4 s on
        ((heading, c),) = [(h, c) for h, c in fenced.items() if abs(x[i] - c) < hw]
        assert (x[j] - x[i]) * heading < -1.0, (seed, i, heading, x[i], x[j])


def test_people_and_walker_stay_on_the_walkways(world):
    scene = world.scene
    b = scene.boxes
    building = np.array([kind == "building" for kind in scene.box_kinds])
    lo, hi = b.lo[building, :2], b.hi[building, :2]

    def in_building(xy, radius):
        near = np.clip(xy[:, None, :], lo[None], hi[None])  # nearest point of each box
        return (np.linalg.norm(xy[:, None, :] - near, axis=-1) < radius).any(axis=1)

    t = np.arange(0.0, 60.0, 0.2)
    rects = scene.street_rects()
    on_side = set()
    for p in scene.people:
        xy, _, _ = p.state(t)
        assert not in_building(xy, p.radius).any(), p.person_id
        for k in range(1, len(rects)):
            x0, y0, x1, y1 = rects[k]
            deep = (xy[:, 0] > x0) & (xy[:, 0] < x1) & (np.abs(xy[:, 1]) > scene.half_width + 2)
            deep &= (xy[:, 1] > y0) & (xy[:, 1] < y1)
            if deep.any():
                on_side.add(k)
    assert on_side == set(range(1, len(rects)))  # people in every side street
    kinds = {p.kind for p in scene.people}
    assert {"stroller", "crosser", "stander"} <= kinds
    assert not in_building(world.walk.body_xy, 0.25).any()


def test_no_building_stands_on_a_walkway(world):
    scene = world.scene
    b = scene.boxes
    for x0, y0, x1, y1 in scene.street_rects():
        overlap = (b.lo[:, 0] < x1 - 1e-6) & (b.hi[:, 0] > x0 + 1e-6)
        overlap &= (b.lo[:, 1] < y1 - 1e-6) & (b.hi[:, 1] > y0 + 1e-6)
        kinds = {scene.box_kinds[i] for i in np.flatnonzero(overlap)}
        assert "building" not in kinds, (x0, y0, x1, y1)


def test_the_family_differs_from_the_training_streets(world):
    scene = world.scene
    kinds = set(scene.box_kinds) | set(scene.cylinder_kinds)
    assert {"tree", "bollard", "bin"} <= kinds
    assert not {"pillar", "bench", "kerb"} & kinds
    building = np.array([kind == "building" for kind in scene.box_kinds])
    rgb = scene.boxes.color[building]
    assert (rgb[:, 2] >= rgb[:, 0]).all()  # cool fronts; the straight ones are warm
    straight = build_world(with_preset(SynthOptions(seed=7, duration_s=5.0), "sight")).scene
    warm = straight.boxes.color[np.array([k == "building" for k in straight.box_kinds])]
    assert (warm[:, 0] > warm[:, 2]).mean() > 0.8


def _ground_tint(world, t_s: float) -> np.ndarray:
    """Mean colour (RGB, 0-255) of the ground pixels of the stored camera's frame at walk
    time ``t_s``, as rendered."""
    f = _frame_at(world, t_s)
    cam = upright_world_T_cameras(world)[f]
    t = float(world.walk_time(world.frame_t_ns[f]))
    frame = render_labelled(world.scene, cam, t, SIZE, FOCAL, supersample=1)
    return frame.image[frame.label == GROUND].reshape(-1, 3).mean(0)


def test_the_corners_family_turns_like_the_junctions_in_the_training_look(world):
    """The training family with side streets: the junction family's walkways, fences and
    turns, but the straight family's furniture, warm fronts, paving and sun, and yellow
    fences where the test family has red hoardings."""
    corners = build_world(with_preset(SynthOptions(seed=7, duration_s=60.0), "human-corners"))
    scene = corners.scene
    assert len(scene.streets) >= 2 and 1 <= len(fence_xs(scene)) <= 2
    assert _turns_into_side_streets(corners)
    kinds = set(scene.box_kinds) | set(scene.cylinder_kinds)
    assert {"pillar", "bench", "planter"} <= kinds
    assert not {"tree", "bollard", "bin", "kiosk"} & kinds
    building = np.array([k == "building" for k in scene.box_kinds])
    warm = scene.boxes.color[building]
    assert (warm[:, 0] > warm[:, 2]).mean() > 0.8  # as the straight family's fronts
    fence = np.array([k == "fence" for k in scene.box_kinds])
    straight = build_world(with_preset(SynthOptions(seed=7, duration_s=5.0), "human")).scene
    assert np.allclose(scene.sun_dir, straight.sun_dir)
    assert not np.allclose(scene.sun_dir, world.scene.sun_dir)
    yellow = scene.boxes.color[fence]
    red = world.scene.boxes.color[np.array([k == "fence" for k in world.scene.box_kinds])]
    assert (yellow[:, 1] > 0.6).all() and (red[:, 1] < 0.3).all()
    # rendered: warm checkerboard underfoot on the corners, blue-grey setts on the junctions
    # (measured at seed 7, 10 s in: RGB 130/125/115 against 97/100/105)
    r, _, b = _ground_tint(corners, 10.0)
    assert r > b + 8
    r, _, b = _ground_tint(world, 10.0)
    assert b > r + 4


def test_dataset_locations_name_their_own_family():
    cfg = SynthDatasetConfig(
        locations=(Location(1), Location(2, layout="corners"), Location(3)),
        n_test=1,
        test_layout="junctions",
    )
    assert [cfg.location_name(x) for x in cfg.locations] == [
        "street_1",
        "corners_2",
        "junctions_3",
    ]
    assert cfg.test_locations == ("junctions_3",)
    with pytest.raises(Exception, match="location 2: layout must be one of .*corners.*'curvy'"):
        SynthDatasetConfig(locations=(Location(1), Location(2, layout="curvy")))


def _straight_digest(opts: SynthOptions) -> str:
    """The static scene, the route and the people (placed without a walker schedule) and a
    ray-cast frame of primitive ids: what the layouts share code for, independent of the
    walker's behaviour simulation."""
    h = hashlib.sha256()
    rng = np.random.default_rng(opts.seed)
    scene = street.build_static_scene(opts.scene, rng)
    h.update(json.dumps(scene.to_json(), sort_keys=True).encode())
    h.update(np.round(walker_mod.plan_route(scene, 120.0).xy, 6).tobytes())
    scene = crowd.with_people(scene, rng, [])
    h.update(json.dumps(scene.to_json(), sort_keys=True).encode())
    prims = primitives_at(scene, people_state(scene.people, 5.0))
    R = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])  # camera Z along +X, Y down
    _, pid = cast_culled(prims, np.array([2.0, -1.0, 1.6]), R @ pinhole_rays(48, 20.0))
    h.update(pid.astype(np.int64).tobytes())
    return h.hexdigest()


def test_straight_streets_are_as_before_there_were_layouts():
    """Digests computed with the toolkit before the layout option existed (19fd2b7); the
    busy street's since the people have a neck (its cast frame shows people), computed
    the same on 19fd2b7 with only that change and with the layouts."""
    busy = SceneOptions(
        walkway_width_m=6.0,
        planters_per_100m=12.0,
        overhangs_per_100m=3.0,
        crowd_per_100m2=4.0,
        lane_walkers_per_100m=100.0,
    )
    assert (
        _straight_digest(SynthOptions(seed=3))
        == "bc5140625767aeed68ac140513089fec01ebf714ebd53dd4c1b7d7d4ee7c2710"
    )
    assert (
        _straight_digest(SynthOptions(seed=5, scene=busy))
        == "e92e90a069423c437639d13fa545b85bd12379f05795eede47a5f25d30770725"
    )
    opts = SynthOptions(seed=3)
    assert "layout" not in opts.to_json()["scene"]  # scene.json as it was
    assert replace(opts, scene__layout="junctions").to_json()["scene"]["layout"] == "junctions"


def test_cli_builds_a_junction_street(tmp_path):
    args = ["synth", "--out", str(tmp_path), "--name", "j", "--preset", "sight-junctions"]
    args += ["--duration", "1", "--size", "64", "--frame-stride", "10", "--quiet"]
    r = CliRunner().invoke(and_build, args)
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "j" / "ground_truth" / "scene.json").read_text())
    assert meta["options"]["scene"]["layout"] == "junctions"
    assert len(meta["scene"]["streets"]) >= 2
    assert meta["options"]["scene"]["lane_walkers_per_100m"] > 0  # the sight values too
    r = CliRunner().invoke(and_build, [*args[:4], "k", *args[5:], "--layout", "straight"])
    assert r.exit_code == 0, r.output
    meta = json.loads((tmp_path / "k" / "ground_truth" / "scene.json").read_text())
    assert "layout" not in meta["options"]["scene"] and "streets" not in meta["scene"]


def test_dataset_config_puts_the_test_streets_on_another_family():
    cfg = SynthDatasetConfig(
        locations=(Location(1), Location(2), Location(3)), n_test=1, test_layout="junctions"
    )
    assert [cfg.location_name(x) for x in cfg.locations] == ["street_1", "street_2", "junctions_3"]
    assert cfg.test_locations == ("junctions_3",)
    assert [cfg.layout_of(x) for x in cfg.locations] == [None, None, "junctions"]
    with pytest.raises(Exception, match="test_layout"):
        SynthDatasetConfig(locations=(Location(1),), test_layout="curvy")


def test_dataset_build_synthesises_the_test_street_on_the_junctions_layout(tmp_path):
    cfg = SynthDatasetConfig(
        locations=(Location(1, 1.7), Location(2, 1.7)),
        duration_s=8.0,
        render_px=32,
        frame_px=32,
        focal_px=9.375,
        clip_stride_s=0.6,
        test_layout="junctions",
    )
    build_synthetic_dataset(cfg, tmp_path, say=lambda *a: None)
    scenes = {
        p.parent.parent.name: json.loads(p.read_text())
        for p in (tmp_path / "recordings").glob("*/ground_truth/scene.json")
    }
    assert set(scenes) == {"street_1", "junctions_2"}
    assert "streets" not in scenes["street_1"]["scene"]
    assert scenes["junctions_2"]["options"]["scene"]["layout"] == "junctions"
    recs = json.loads((tmp_path / "dataset" / "meta" / "recordings.json").read_text())
    assert recs["junctions_2"]["split"] == "test" and recs["street_1"]["split"] == "train"
    assert recs["junctions_2"]["clips"] > 0


def test_bad_layouts_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="layout must be one of straight, junctions, corners"):
        SceneOptions(layout="curvy")
    with pytest.raises(ValueError, match="junctions layout needs walkway_width_m <= 10"):
        SceneOptions(layout="junctions", walkway_width_m=12.0)
    r = CliRunner().invoke(and_build, ["synth", "--out", "x", "--layout", "curvy"])
    assert r.exit_code != 0 and "curvy" in r.output


def test_dataset_config_takes_bare_seeds():
    """``locations=(31, 35)`` as the docs write it: each seed is ``Location(seed)``."""
    from and_dataset.core.errors import AndError

    cfg = SynthDatasetConfig(locations=(31, Location(35, layout="junctions")))
    assert cfg.locations == (Location(31), Location(35, layout="junctions"))
    with pytest.raises(AndError, match="locations: '31' is neither a Location nor a seed"):
        SynthDatasetConfig(locations=("31",))
