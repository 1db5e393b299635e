"""People who give way (``SceneOptions.give_way_m``): a walking person steps aside from the
walker coming towards them, eases in and out, and goes back to their path."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from and_dataset.lookout.evaluate.people import _person
from and_dataset.synthetic import SynthOptions, build_world
from and_dataset.synthetic.give_way import LATERAL_SPEED, WALKER_RADIUS_M, dodge
from and_dataset.synthetic.options import replace
from and_dataset.synthetic.presets import with_preset
from and_dataset.synthetic.scene import Person

T = np.arange(0.0, 20.0, 0.05)


def _stroller() -> Person:
    """Walks +X along y = 0 from x = 0 (t = 0) to x = 24 at 1.2 m/s."""
    grey = np.full(3, 0.5)
    return Person(
        person_id=7,
        kind="stroller",
        path_xy=np.array([[0.0, 0.0], [24.0, 0.0]]),
        speed=1.2,
        pause_s=1.0,
        phase_s=0.0,
        height=1.75,
        radius=0.2,
        facing=0.0,
        shirt=grey,
        trousers=grey,
        skin=grey,
        hair=grey,
    )


def _distance(p: Person, walker_xy: np.ndarray) -> np.ndarray:
    xy, _, _ = p.state(T)
    return np.hypot(*(xy - walker_xy).T)


def test_a_person_steps_round_a_walker_standing_in_their_path():
    p = _stroller()
    walker = np.tile([10.0, 0.1], (len(T), 1))  # standing 10 cm left of the person's line
    assert _distance(p, walker).min() < 0.15  # on their path they walk into it
    table = dodge(p, T, walker, gap=0.3, y_max=3.0)
    assert table is not None
    moved = dataclasses.replace(p, dodge=table)
    clear = p.radius + WALKER_RADIUS_M + 0.3
    d = _distance(moved, walker)
    # Measured 0.719 against a clearance of 0.72: the bodies keep the gap to 1 mm, at the
    # moment the walker falls behind the person's shoulder and the person eases back.
    assert d.min() >= clear - 0.002, (d.min(), clear)
    xy, _, _ = moved.state(T)
    _, dxy = table
    assert (dxy[:, 1] <= 1e-9).all()  # away from the walker: to the right (-Y)
    # Eased: the side-step never changes faster than LATERAL_SPEED.
    off = xy - p.state(T)[0]
    rate = np.abs(np.diff(off[:, 1])) / np.diff(T)
    assert rate.max() <= LATERAL_SPEED + 1e-6, rate.max()
    # Back on the path well before and after the encounter (10 m along it at 1.2 m/s).
    far = np.abs(T * 1.2 - 10.0) > 6.0
    assert np.abs(off[far]).max() == 0.0
    assert np.abs(off).max() > 0.5  # the step itself: about the clearance


def test_no_side_step_for_a_walker_behind_or_away_from_the_path():
    p = _stroller()
    behind = np.stack([T * 1.2 - 2.0, np.full(len(T), 0.1)], axis=1)  # follows 2 m behind
    assert dodge(p, T, behind, gap=0.3, y_max=3.0) is None
    aside = np.tile([10.0, 1.5], (len(T), 1))  # 1.5 m beside the path: room enough
    assert dodge(p, T, aside, gap=0.3, y_max=3.0) is None


def test_side_steps_stay_on_the_walkway():
    p = dataclasses.replace(_stroller(), path_xy=np.array([[0.0, -2.7], [24.0, -2.7]]))
    walker = np.tile([10.0, -2.6], (len(T), 1))  # left of the person, who is at the wall
    moved = dataclasses.replace(p, dodge=dodge(p, T, walker, gap=0.3, y_max=3.0))
    xy, _, _ = moved.state(T)
    assert xy[:, 1].min() >= -3.0 + p.radius - 1e-9


def test_side_steps_survive_scene_json():
    p = _stroller()
    walker = np.tile([10.0, 0.1], (len(T), 1))
    moved = dataclasses.replace(p, dodge=dodge(p, T, walker, gap=0.3, y_max=3.0))
    back = _person(Person, json.loads(json.dumps(moved.to_json())))
    t = np.random.default_rng(0).uniform(0, 20, 500)
    np.testing.assert_array_equal(back.state(t)[0], moved.state(t)[0])
    assert "dodge_t" not in p.to_json()  # a person without side-steps is written as before


def test_people_of_a_world_give_way_to_its_walker():
    """On the sight preset's street (seed 42, 30 s), people walking into the walker: the
    time the walker's body and a walking person's body are closer than 15 cm."""
    opts = with_preset(SynthOptions(seed=42, duration_s=30.0, image_size=64), "sight")

    def close_s(gap: float) -> float:
        w = build_world(replace(opts, scene__give_way_m=gap))
        t = np.arange(0.0, 30.0, 0.05)
        eye = np.stack([np.interp(t, w.walk.t_s, w.walk.world_T_cpf[:, k, 3]) for k in (0, 1)])
        total = 0.0
        for p in w.scene.people:
            xy, _, speed = p.state(t)
            gap_m = np.hypot(*(xy.T - eye)) - p.radius - WALKER_RADIUS_M
            total += 0.05 * float(((gap_m < 0.15) & (speed > 0)).sum())
        return total

    before, after = close_s(0.0), close_s(0.3)
    assert before > 1.0, before  # people walk into the walker on their own paths
    assert after < 0.3 * before, (before, after)  # measured 7.4 s and 1.9 s
