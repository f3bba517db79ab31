"""The simulator's image sets, scenes and renderer: invariants on small renders."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appmap.errors import AppmapError
from appmap.records import Pose2D
from recorders.sim import textures
from recorders.sim.render import ELEVATION_MAX_DEG, ELEVATION_MIN_DEG, Renderer
from recorders.sim.build import build_scene
from recorders.sim.people import walking_people
from recorders.sim.scene import LIGHTINGS, Person
from recorders.sim.sets import IMAGE_SETS, SET_NAMES, get_set, grid_positions

ROWS, COLS = 56, 256
SET = "office"  # 6 x 8 positions, 0.5 m apart: the grid spans 2.5 m x 3.5 m


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    return Renderer(build_scene(SET, "day", seed=0))


def _pano(renderer: Renderer, x: float, y: float, yaw: float = 0.0, **kw) -> np.ndarray:
    return renderer.render_panorama(Pose2D(x, y, yaw), ROWS, COLS, ELEVATION_MIN_DEG,
                                    ELEVATION_MAX_DEG, **kw)


def _grey(image: np.ndarray) -> np.ndarray:
    return image.astype(np.float64).mean(axis=2)


def _diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(_grey(a) - _grey(b)).mean())


# ------------------------------------------------------------------ sets


def test_unknown_set_names_the_valid_ones():
    with pytest.raises(AppmapError) as err:
        get_set("attic")
    assert "attic" in str(err.value)
    for name in SET_NAMES:
        assert name in str(err.value)


def test_set_table_matches_the_papers():
    sizes = {s.name: (s.nx, s.ny, s.step_m, s.pano_rows, s.pano_cols) for s in IMAGE_SETS}
    assert sizes["lab1"] == (10, 15, 0.3, 56, 256)
    assert sizes["corridor2"] == (35, 10, 0.1, 56, 256)
    assert sizes["combined"] == (36, 11, 0.1, 41, 256)
    # the papers' Table 1: images in sub-grids A-D of the living room and the kitchen
    living, kitchen = get_set("living-room"), get_set("kitchen")
    assert [len(grid_positions(living, s)) for s in living.subgrid_steps_m] == [242, 66, 32, 18]
    assert [len(grid_positions(kitchen, s)) for s in kitchen.subgrid_steps_m] == [108, 30, 12, 9]
    with pytest.raises(AppmapError):
        grid_positions(living, 0.25)


def test_grid_positions_are_a_serpentine_from_the_origin():
    image_set = get_set("lab1")
    grid = grid_positions(image_set)
    assert grid.xy.shape == (150, 2) and len(grid) == 150
    assert grid.xy[0].tolist() == [0.0, 0.0]
    assert grid.ix[:10].tolist() == list(range(10))  # first row towards +x
    assert grid.ix[10:20].tolist() == list(range(9, -1, -1))  # then back
    assert set(grid.iy[10:20].tolist()) == {1}
    np.testing.assert_allclose(grid.xy, np.stack([grid.ix, grid.iy], 1) * 0.3)
    steps = np.linalg.norm(np.diff(grid.xy, axis=0), axis=1)
    np.testing.assert_allclose(steps, 0.3)  # neighbours only: a drive, no jumps
    assert sorted(zip(grid.ix.tolist(), grid.iy.tolist())) == [
        (i, j) for i in range(10) for j in range(15)]


# ------------------------------------------------------------------ scenes and textures


@pytest.mark.parametrize("name", SET_NAMES)
def test_furniture_stays_off_the_grid(name):
    image_set = get_set(name)
    scene = build_scene(image_set, "day", seed=1)
    ex, ey = image_set.extent_m
    lo, hi = scene.room.lo, scene.room.hi
    assert lo[0] < -0.4 and lo[1] < -0.4 and hi[0] > ex + 0.4 and hi[1] > ey + 0.4
    for box in scene.furniture:
        if box.lo[2] > 1.0:  # wall cupboards and lamps: above the robot
            continue
        apart = (box.hi[0] < -0.2 or box.lo[0] > ex + 0.2
                 or box.hi[1] < -0.2 or box.lo[1] > ey + 0.2)
        assert apart, f"{box.name} at {box.lo}..{box.hi} is on the grid of {name}"


def test_scenes_are_deterministic_and_seeds_differ():
    a, b = build_scene(SET, "night", seed=3), build_scene(SET, "night", seed=3)
    assert [(x.lo, x.hi) for x in a.furniture] == [(x.lo, x.hi) for x in b.furniture]
    c = build_scene(SET, "night", seed=4)
    assert [(x.lo, x.hi) for x in a.furniture] != [(x.lo, x.hi) for x in c.furniture]
    # lighting does not move the furniture
    d = build_scene(SET, "day", seed=3)
    assert [(x.lo, x.hi) for x in a.furniture] == [(x.lo, x.hi) for x in d.furniture]
    with pytest.raises(AppmapError):
        build_scene(SET, "candlelight")


def test_textures_load_offline_and_are_deterministic():
    for name in ("astronaut", "brick", "coffee"):
        image = textures.photo(name)
        assert image.dtype == np.float32 and image.ndim == 3 and image.shape[2] == 3
        assert image.min() >= 0.0 and image.max() <= 1.0
    np.testing.assert_array_equal(textures.wood((32, 32), 5), textures.wood((32, 32), 5))
    assert not np.array_equal(textures.noise((32, 32), 5), textures.noise((32, 32), 6))
    with pytest.raises(AppmapError):
        textures.photo("nonexistent")


# ------------------------------------------------------------------ rendering


def test_render_shape_and_determinism(renderer):
    a = _pano(renderer, 1.2, 1.7, 0.3)
    assert a.shape == (ROWS, COLS, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, _pano(renderer, 1.2, 1.7, 0.3))
    # a second renderer of a scene built anew gives the same image
    again = Renderer(build_scene(SET, "day", seed=0))
    np.testing.assert_array_equal(a, again.render_panorama(Pose2D(1.2, 1.7, 0.3), ROWS, COLS,
                                                           ELEVATION_MIN_DEG, ELEVATION_MAX_DEG))
    assert 40 < a.mean() < 230 and a.std() > 10


@pytest.mark.parametrize("k", [1, 37, -64])
def test_yaw_by_whole_columns_rolls_content_to_lower_columns(renderer, k):
    """Turning left by k columns' worth (yaw + k * 360/cols) shows at column c what column
    c + k showed before: ``np.roll(before, -k, axis=1)``."""
    before = _pano(renderer, 1.0, 2.0, 0.2)
    after = _pano(renderer, 1.0, 2.0, 0.2 + k * 2 * math.pi / COLS)
    expected = np.roll(before, -k, axis=1)
    err = np.abs(after.astype(int) - expected.astype(int))
    assert err.mean() < 0.1 and err.max() <= 3  # equal up to float rounding of directions
    assert _diff(after, before) > 5 * err.mean() + 1  # the roll is not trivially the identity


def test_catadioptric_unwarps_to_the_panorama(renderer):
    size, cx, r_in, r_out = 400, 199.5, 48.0, 192.0
    pose = Pose2D(1.3, 1.1, -0.7)
    donut = renderer.render_catadioptric(pose, size, size, cx, cx, r_in, r_out,
                                         ELEVATION_MIN_DEG, ELEVATION_MAX_DEG)
    assert donut.shape == (size, size, 3)
    assert donut[0, 0].max() == 0 and donut[200, 200].max() == 0  # outside the ring: black
    pano = renderer.render_panorama(pose, ROWS, COLS, ELEVATION_MIN_DEG, ELEVATION_MAX_DEG)
    # CONVENTIONS section 2, nearest neighbour
    el = ELEVATION_MAX_DEG + (ELEVATION_MIN_DEG - ELEVATION_MAX_DEG) * np.arange(ROWS) / (ROWS - 1)
    az = 2 * np.pi * np.arange(COLS) / COLS
    rho = r_in + (el - ELEVATION_MIN_DEG) / (ELEVATION_MAX_DEG - ELEVATION_MIN_DEG) * (r_out - r_in)
    u = np.rint(cx + rho[:, None] * np.cos(az)[None, :]).astype(int)
    v = np.rint(cx - rho[:, None] * np.sin(az)[None, :]).astype(int)
    unwarped = donut[v, u]
    corr = np.corrcoef(_grey(unwarped).ravel(), _grey(pano).ravel())[0, 1]
    assert corr > 0.8, corr


def test_appearance_changes_smoothly_with_position(renderer):
    x0, y0 = 1.0, 1.5
    base = _pano(renderer, x0, y0)
    steps = [0.002, 0.01, 0.05, 0.2, 0.6]
    diffs = [_diff(base, _pano(renderer, x0 + s, y0 + 0.5 * s)) for s in steps]
    assert all(a < b for a, b in zip(diffs, diffs[1:])), diffs
    assert diffs[0] < 0.5  # 2 mm: well under a grey level on average
    assert diffs[1] < 0.3 * diffs[-1]
    far = _pano(renderer, 2.5, 3.5)
    assert _diff(base, far) > 3 * diffs[0]


def test_lightings_differ_unevenly():
    pose = Pose2D(1.2, 1.8, 0.0)
    images = {lighting: Renderer(build_scene(SET, lighting, seed=0)).render_panorama(
        pose, ROWS, COLS, ELEVATION_MIN_DEG, ELEVATION_MAX_DEG) for lighting in LIGHTINGS}
    day = _grey(images["day"]) + 1.0
    for lighting in ("night", "lamps-off", "dim"):
        ratio = (_grey(images[lighting]) + 1.0) / day
        assert _diff(images[lighting], images["day"]) > 5
        # not one gain for the whole image: the ratio varies across it
        assert ratio.std() / ratio.mean() > 0.08, lighting
        # nor one gain per column or per row
        assert ratio.std(axis=0).mean() > 0.03 and ratio.std(axis=1).mean() > 0.03
    assert images["dim"].mean() < images["day"].mean()
    assert images["night"].mean() < images["day"].mean()


def test_noise_is_seeded(renderer):
    clean = _pano(renderer, 1.0, 1.0)
    a = _pano(renderer, 1.0, 1.0, noise_std=0.02, rng=5)
    np.testing.assert_array_equal(a, _pano(renderer, 1.0, 1.0, noise_std=0.02, rng=5))
    assert not np.array_equal(a, _pano(renderer, 1.0, 1.0, noise_std=0.02, rng=6))
    resid = a.astype(float) - clean
    assert 3.0 < resid[(clean > 20) & (clean < 235)].std() < 7.0  # 0.02 * 255 = 5.1 levels


def test_a_person_hides_only_the_columns_it_covers(renderer):
    clean = _pano(renderer, 1.0, 1.0)
    # 1 m straight ahead: 0.2 m radius covers about +-11.5 degrees around column 0
    seen = _pano(renderer, 1.0, 1.0, occluders=[Person(2.0, 1.0)])
    changed = np.flatnonzero(np.abs(_grey(seen) - _grey(clean)).max(axis=0) > 3)
    assert len(changed) > 0
    offset = (changed + COLS // 2) % COLS - COLS // 2  # columns as -128..127
    assert np.all(np.abs(offset) <= 10)
    # a person standing on the robot is not drawn; walking people are a function of time
    np.testing.assert_array_equal(clean, _pano(renderer, 1.0, 1.0, occluders=[Person(1.0, 1.1)]))
    people = walking_people(renderer.scene, 2, seed=1)
    assert people(3) == people(3) and people(3) != people(4)


@pytest.mark.parametrize("yaw_deg", [0.0, 30.0])
def test_a_person_on_the_left_is_at_a_quarter_turn(renderer, yaw_deg):
    """CONVENTIONS section 2: azimuth grows counter-clockwise with the column index, and in
    the donut image up is the robot's left."""
    yaw = math.radians(yaw_deg)
    x, y = 1.0, 1.0
    left = Person(x - 1.2 * math.sin(yaw), y + 1.2 * math.cos(yaw))  # 1.2 m to the robot's left
    clean = _pano(renderer, x, y, yaw)
    seen = _pano(renderer, x, y, yaw, occluders=[left])
    changed = np.flatnonzero(np.abs(_grey(seen) - _grey(clean)).max(axis=0) > 3)
    assert abs(changed.mean() - COLS / 4) < 2
    donut_args = (400, 400, 199.5, 199.5, 48.0, 192.0)
    clean = renderer.render_catadioptric(Pose2D(x, y, yaw), *donut_args)
    seen = renderer.render_catadioptric(Pose2D(x, y, yaw), *donut_args, occluders=[left])
    v, u = np.nonzero(np.abs(_grey(seen) - _grey(clean)) > 3)
    assert abs(u.mean() - 199.5) < 10 and v.mean() < 199.5 - 60


def test_pose_outside_the_room_is_refused(renderer):
    with pytest.raises(AppmapError):
        _pano(renderer, 50.0, 0.0)


@pytest.mark.parametrize("trajectory", ["route", "loop"])
def test_a_varying_pace_swings_the_steps_over_the_same_path(trajectory):
    """``pace = "varying"``: the same path and frame count, steps from about 0.4 to 1.6 times
    their mean (a steady pace: every step as long); an unknown pace is refused."""
    from recorders.sim.record import SimOptions, drive_poses

    def steps(pace):
        poses = drive_poses(SimOptions(set_name="hall", trajectory=trajectory, pace=pace))
        xy = np.array([p.xy for p in poses])
        return xy, np.hypot(*np.diff(xy, axis=0).T)

    steady_xy, steady = steps("steady")
    varying_xy, varying = steps("varying")
    assert len(varying_xy) == len(steady_xy)
    np.testing.assert_allclose(varying_xy[[0, -1]], steady_xy[[0, -1]], atol=1e-9)
    assert steady.std() / steady.mean() < 0.06     # (chords of the tight bends)
    assert 0.3 < varying.std() / varying.mean() < 0.5
    assert varying.max() / varying.min() > 3.0
    with pytest.raises(AppmapError, match="unknown pace"):
        drive_poses(SimOptions(set_name="hall", trajectory=trajectory, pace="brisk"))
