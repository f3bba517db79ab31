"""The map (appmap.mapping) on synthetic drives with known truth, and the seed's published map
against the layout the code before the rebuild gave."""

from __future__ import annotations

import math

import numpy as np
import pytest

from appmap.config import load_config
from appmap.errors import ConfigError
from appmap.mapping.quality import evaluate_map
from appmap.mapping import AppearanceParams, MapParams, OdometryParams, TopologicalMap
from appmap.mapping.appearance import NeighbourIndex
from appmap.mapping.noise import NoiseModel, fit_noise, fit_range
from appmap.mapping.posegraph import PoseGraph
from appmap.mapping.seed import SeedMap
from tests.conftest import ROOT, TEST_DATA
from tests.synthetic import position_features, serpentine



def route(n: int, step: float, seed: int = 0) -> np.ndarray:
    """A smooth wiggly drive, ``n`` steps of about ``step``."""
    s = np.linspace(0.0, 1.0, 4000)
    x = 6.0 * s
    y = 0.25 * np.sin(2 * math.pi * 2 * s + seed) + 0.08 * np.sin(2 * math.pi * 5 * s)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    at = np.linspace(0.0, min(arc[-1], n * step), n)
    return np.column_stack([np.interp(at, arc, x), np.interp(at, arc, y)])


def fourier_features(xy: np.ndarray, sigma_m: float = 0.5) -> np.ndarray:
    """Descriptors of the positions (distance about linear near a point, saturating)."""
    return position_features(xy, d=256, sigma_m=sigma_m, noise=0.002)


def headings_along(xy: np.ndarray) -> np.ndarray:
    d = np.diff(xy, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    return np.concatenate([yaw, yaw[-1:]])


def odometry(xy: np.ndarray, yaw: np.ndarray, seed: int, walk_deg: float = 1.0,
             scale: float = 0.0) -> np.ndarray:
    """(n, 3) odometry poses from the true steps: a heading random walk of ``walk_deg`` per
    step (no bias) and a scale error."""
    rng = np.random.default_rng(seed)
    out = np.zeros((len(xy), 3))
    out[0] = (xy[0, 0], xy[0, 1], yaw[0])
    for t in range(1, len(xy)):
        c, s = math.cos(yaw[t - 1]), math.sin(yaw[t - 1])
        dx, dy = xy[t] - xy[t - 1]
        fwd, lat = (c * dx + s * dy) * (1 + scale), -s * dx + c * dy
        dyaw = math.remainder(yaw[t] - yaw[t - 1], 2 * math.pi) + math.radians(walk_deg) * \
            rng.normal()
        h = out[t - 1, 2]
        out[t] = (out[t - 1, 0] + math.cos(h) * fwd - math.sin(h) * lat,
                  out[t - 1, 1] + math.sin(h) * fwd + math.cos(h) * lat, h + dyaw)
    return out


def quality(xy: np.ndarray, truth: np.ndarray, step: float, reflect: bool = False):
    return evaluate_map(np.asarray(xy), truth, step=step, allow_reflection=reflect)


def build(desc, odom, yaw_true, params=MapParams(), noise_deg: float = 0.3, seed: int = 0,
          wrong: dict[int, int] | None = None):
    """The map of a drive; the heading of a closure is the true relative yaw plus noise."""
    rng = np.random.default_rng(seed + 100)
    tmap = TopologicalMap(params, heading=lambda orient, nodes: np.array(
        [yaw_true[int(orient)] - yaw_true[j] + math.radians(noise_deg) * rng.normal()
         for j in nodes]))
    for t in range(len(desc)):
        o = None if odom is None else odom[t]
        tmap.update(desc[t], None if o is None else o[:2], t * 200_000_000,
                    None if o is None else o[2], orientation=np.array(t))
    tmap.finish()
    return tmap


# -- the seed's published map ------------------------------------------------------------------

def test_the_seeds_published_map_is_unchanged():
    """configs/seed_map.toml gives, on office's descriptors, the layout the former
    appmap/topomap.py gave (tests/data/seed_map_office.npz, made by that code)."""
    ref = np.load(TEST_DATA / "seed_map_office.npz")
    config = load_config(ROOT / "configs" / "seed_map.toml")
    assert config.map.method == "seed" and not config.map.use_odometry
    tmap = TopologicalMap(config.map)
    for d, stamp in zip(ref["desc"], ref["stamps"]):
        tmap.update(d, None, int(stamp))
    tmap.finish()
    np.testing.assert_allclose(tmap.positions, ref["xy"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(tmap.edges, ref["edges"])
    assert tmap.mode == "seed" and np.isnan(tmap.headings).all()


def test_seed_map_class_alone_gives_the_same_layout():
    ref = np.load(TEST_DATA / "seed_map_office.npz")
    seed = SeedMap()
    for d in ref["desc"]:
        seed.update(d)
    np.testing.assert_allclose(seed.positions, ref["xy"], rtol=0, atol=1e-9)


# -- the pose graph ------------------------------------------------------------------------------

def test_a_heading_random_walk_is_corrected_by_closures():
    xy = serpentine(12, 8, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=3, walk_deg=1.0)
    step = 0.1
    dead = quality(odom[:, :2], xy, step)
    tmap = build(fourier_features(xy), odom, yaw)
    mapped = quality(tmap.positions, xy, step)
    assert tmap.mode == "posegraph" and len(tmap.edges) > len(xy)  # closures were accepted
    assert dead.disparity > 0.005  # the walk bends the grid
    assert mapped.disparity < 0.25 * dead.disparity
    assert mapped.neighbours >= dead.neighbours
    heading_error = np.abs(np.remainder(tmap.headings - yaw - (tmap.headings[0] - yaw[0])
                                        + math.pi, 2 * math.pi) - math.pi)
    assert np.degrees(np.median(heading_error)) < 2.0


def test_a_wrong_closure_ends_no_worse_than_dead_reckoning():
    """A closure to the far side of the grid whose heading and range both agree with nothing:
    the gate, the robust kernel or the final check keep it out of the map."""
    xy = serpentine(10, 6, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=1, walk_deg=0.5)
    graph = PoseGraph(OdometryParams())
    desc = fourier_features(xy)
    rng = np.random.default_rng(0)
    index = NeighbourIndex(4)
    for t in range(len(xy)):
        near, near_d = index.add(desc[t])
        prev = float(np.linalg.norm(desc[t] - desc[t - 1])) if t else None
        if t == 45:  # a perfect-looking match to node 2, at the far side, 90 degrees off
            near, near_d = np.concatenate([[2], near]), np.concatenate([[near_d[0] * 0.5],
                                                                        near_d])

        def heading_to(j, t=t):
            if t == 45 and j == 2:
                return math.pi / 2
            return float(yaw[t] - yaw[j] + math.radians(0.3) * rng.normal())
        graph.add(tuple(odom[t]), prev, heading_to(t - 1) if t else None, near, near_d,
                  lambda nodes: np.array([heading_to(j) for j in nodes]))
    graph.solve(final=True)
    assert (2, 45) not in {tuple(p) for p in graph.closure_pairs()}
    dead = quality(odom[:, :2], xy, 0.1)
    mapped = quality(graph.poses[:, :2], xy, 0.1)
    assert mapped.disparity <= dead.disparity


def test_the_factor_graph_from_its_caches_equals_one_built_afresh():
    """The solves of a pass reuse the odometry's factors and the closures' (built once per
    noise model, bias and estimate); a graph so assembled has the error, at any poses, of
    one built from nothing, for other closure sets, after a new node and after a solve."""
    xy = serpentine(8, 5, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=3, walk_deg=1.0)
    desc = fourier_features(xy)
    rng = np.random.default_rng(4)
    graph, index = PoseGraph(OdometryParams()), NeighbourIndex(4)

    def heading_to(t):
        return lambda nodes: np.array([yaw[t] - yaw[j] + 0.005 * rng.normal() for j in nodes])

    def check():
        m = graph._m
        for _ in range(3):
            heading, ranged = rng.random(m) < 0.7, rng.random(m) < 0.5
            cached = graph._graph(heading, ranged)
            fresh = PoseGraph.__new__(PoseGraph)
            fresh.__dict__.update(graph.__dict__, _odometry_cache=None, _closure_cache={})
            afresh = fresh._graph(heading, ranged)
            assert cached.size() == afresh.size() > graph.n
            poses = graph._values(graph.poses + 0.01 * rng.normal(size=graph.poses.shape))
            assert cached.error(poses) == afresh.error(poses)
    for t in range(len(xy)):
        near, near_d = index.add(desc[t])
        prev = float(np.linalg.norm(desc[t] - desc[t - 1])) if t else None
        graph.add(tuple(odom[t]), prev, float(heading_to(t)([t - 1])[0]) if t else None,
                  near, near_d, heading_to(t))
        if t in (20, 21, 39):
            check()
        if t in (20, 39):
            graph.solve(final=t == 39)
            check()


def test_closures_that_disagree_with_the_odometry_leave_dead_reckoning():
    """Every closure lies (a constant 20 degree heading error): the map does not bend the
    odometry beyond its noise model; it ends no worse than dead reckoning."""
    xy = serpentine(10, 6, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=2, walk_deg=1.0)
    rng = np.random.default_rng(5)
    tmap = TopologicalMap(MapParams(), heading=lambda orient, nodes: np.array(
        [yaw[int(orient)] - yaw[j] + math.radians(20.0) * (1 if (int(orient) + j) % 2 else -1)
         + 0.001 * rng.normal() for j in nodes]))
    for t in range(len(xy)):
        tmap.update(fourier_features(xy)[t], odom[t, :2], t * 10, odom[t, 2],
                    orientation=np.array(t))
    tmap.finish()
    dead = quality(odom[:, :2], xy, 0.1)
    assert quality(tmap.positions, xy, 0.1).disparity <= dead.disparity


def test_the_noise_model_is_learnt_from_the_pairs():
    """fit_noise on pairs drawn from a known model: a parallax gradient, a heading noise
    growing with the separation, a drift over the travel, and a share of wrong matches with
    uniform headings; it recovers each."""
    rng = np.random.default_rng(0)
    step = 0.1
    w = np.radians([4.0, 15.0])  # rad/m
    s0, c, q = math.radians(0.4), math.radians(3.0), math.radians(1.0) ** 2  # c: rad/m
    count = 3000
    travel = np.where(rng.random(count) < 0.5, step * rng.integers(1, 3, count),
                      step * rng.uniform(2, 60, count))
    angle = rng.uniform(-math.pi, math.pi, count)
    sep = np.minimum(travel, step * rng.uniform(0.5, 1.5, count))
    delta = sep[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    e = delta @ w + rng.normal(size=count) * np.sqrt(s0 ** 2 + (c * sep) ** 2 + q * travel)
    wrong = rng.random(count) < 0.1
    e[wrong] = rng.uniform(-math.pi, math.pi, wrong.sum())
    pairs = {"e": e, "delta": delta, "travel": travel, "dist": sep, "odo_m": sep,
             "ranged": np.zeros(count, bool), "consecutive": travel <= 1.001 * step}
    got = fit_noise(NoiseModel.nominal(step, 1.0), pairs)
    np.testing.assert_allclose(got.w, w, atol=math.radians(2.0))
    assert got.q == pytest.approx(q, rel=0.3)
    # a median absolute value, so the wrong matches widen it a little (conservative)
    assert math.sqrt(got.heading_var(step)) == pytest.approx(
        math.sqrt(s0 ** 2 + (c * step) ** 2), rel=0.35)
    assert got.outlier == pytest.approx(0.1, abs=0.05)


def test_a_range_fit_that_nothing_fits_keeps_the_model():
    """Distances far beyond the model (every pair a wrong match): the fit keeps the model it
    had instead of dividing by nothing."""
    got = np.linspace(50.0, 60.0, 40)
    ratio, sigma_r, a, floor = fit_range(got, np.full(40, 1.0), np.full(40, 0.1), 0.1, 0.1,
                                         0.01, 0.03, learn_floor=True)
    assert (ratio, sigma_r, a, floor) == (0.1, 0.01, 0.03, 0.0)


def test_the_range_calibration_learns_the_floor_and_never_a_negative_one():
    """Metres = ratio (D - floor): a descriptor distance with a floor (two frames at one
    place are apart in descriptor space) and 5 % wrong matches gives back its line; a line
    whose intercept would put a place away from itself (a negative floor) is fitted through
    0 instead."""
    rng = np.random.default_rng(3)
    metres = rng.uniform(0.0, 0.3, 200)
    dist = 0.05 + metres / 2.0 + rng.normal(0.0, 0.002, 200)
    got = metres.copy()
    got[:10] = rng.uniform(0.0, 0.3, 10)  # wrong matches
    ratio, _, _, floor = fit_range(got, dist, np.full(200, 3.0), 0.1, 1.0, 0.05, 0.03,
                                   learn_a=False, learn_floor=True)
    assert ratio == pytest.approx(2.0, rel=0.03)
    assert floor == pytest.approx(0.05, abs=0.005)
    # the same pairs with the distance shifted down: the intercept is negative
    ratio, _, _, floor = fit_range(got, dist - 0.08, np.full(200, 3.0), 0.1, 1.0, 0.05, 0.03,
                                   learn_a=False, learn_floor=True)
    assert floor == 0.0
    assert ratio > 0


def test_closures_the_headings_cannot_verify_leave_dead_reckoning():
    """A descriptor that aliases (every match but the previous frame measures a random
    heading): no closure can be verified, the map is the odometry as it is."""
    xy = serpentine(10, 6, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=4, walk_deg=0.5)
    rng = np.random.default_rng(9)

    def heading(orient, j):
        t = int(orient)
        if j == t - 1:
            return float(yaw[t] - yaw[j] + math.radians(0.3) * rng.normal())
        return float(rng.uniform(-math.pi, math.pi))
    tmap = TopologicalMap(MapParams(), heading=lambda orient, nodes: np.array(
        [heading(orient, int(j)) for j in nodes]))
    for t in range(len(xy)):
        tmap.update(fourier_features(xy)[t], odom[t, :2], t * 10, odom[t, 2],
                    orientation=np.array(t))
    tmap.finish()
    # (the odometry's step lengths smoothed, appmap.mapping.speed: its steps are exact here,
    # and come out within micrometres)
    np.testing.assert_allclose(tmap.positions - tmap.positions[0], odom[:, :2] - odom[0, :2],
                               atol=1e-4)


def test_a_heading_bias_of_the_odometry_is_learnt():
    """Odometry with a constant heading bias (1.5 deg/m) and little noise: the pose graph
    learns the bias from its closures and ends far better than dead reckoning."""
    xy = serpentine(12, 8, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=5, walk_deg=0.1)
    steps = np.hypot(*np.diff(xy, axis=0).T)
    bias = math.radians(1.5)
    odom[:, 2] += np.concatenate([[0.0], np.cumsum(bias * steps)])
    odom[1:, :2] = odom[0, :2] + np.cumsum(np.stack([
        np.cos(odom[:-1, 2]) * steps, np.sin(odom[:-1, 2]) * steps], axis=1), axis=0)
    tmap = build(fourier_features(xy), odom, yaw)
    assert tmap.pose_graph.bias == pytest.approx(-bias, abs=math.radians(0.4))
    dead = quality(odom[:, :2], xy, 0.1)
    assert quality(tmap.positions, xy, 0.1).disparity < 0.25 * dead.disparity


def test_every_update_reports_the_maps_energy():
    """The energy trace the viewer draws: the pose graph's cost (GTSAM's error) or the
    appearance layout's spring energy, finite and non-empty at every insertion."""
    xy = serpentine(8, 5, 0.1)
    yaw = headings_along(xy)
    odom = odometry(xy, yaw, seed=6)
    for use in (True, False):
        tmap = TopologicalMap(MapParams(use_odometry=use), heading=lambda o, nodes: np.array(
            [yaw[int(o)] - yaw[j] for j in nodes]))
        for t in range(len(xy)):
            up = tmap.update(fourier_features(xy)[t], odom[t, :2], t * 10, odom[t, 2],
                             orientation=np.array(t))
            assert up.energy.size >= 1 and np.all(np.isfinite(up.energy))
            assert up.energy.size == (2 if up.global_pass else 1)
        last = tmap.finish()
        assert last is not None and last.energy.size == 2 and last.energy[-1] >= 0
        if use:
            assert last.energy[-1] == tmap.pose_graph.cost  # GTSAM's error after the last solve
        else:  # sum (|x_i - x_j| - d_ij)^2 / 2 over the graph's edges, d in NN units
            pairs = tmap.edges
            d = np.linalg.norm(tmap.descriptors[pairs[:, 0]].astype(float)
                               - tmap.descriptors[pairs[:, 1]], axis=1)
            length = np.hypot(*(tmap.positions[pairs[:, 0]] - tmap.positions[pairs[:, 1]]).T)
            scale = np.median(tmap._index.neighbours(1)[1][:, 0])
            assert last.energy[-1] == pytest.approx(0.5 * np.sum(((length - d) / scale) ** 2),
                                                    rel=1e-3)


# -- the appearance-only map ---------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["grid", "route"])
def test_a_route_and_a_grid_both_map_from_appearance(kind):
    xy = serpentine(14, 10, 0.1) if kind == "grid" else route(300, 0.02)
    step = 0.1 if kind == "grid" else 0.02
    desc = fourier_features(xy, sigma_m=0.3 if kind == "grid" else 0.15)
    tmap = build(desc, None, headings_along(xy), MapParams(use_odometry=False))
    q = quality(tmap.positions, xy, step, reflect=True)
    assert tmap.mode == "appearance" and np.isnan(tmap.headings).all()
    assert q.disparity < (0.02 if kind == "grid" else 0.03)
    assert q.neighbours > 0.7


def test_an_unordered_image_set_maps_too():
    """Frames of a grid in random order: no consecutive pair looks like neighbours, so the
    order prior adds nothing and the neighbourhood alone lays it out."""
    xy = serpentine(12, 9, 0.1)
    order = np.random.default_rng(1).permutation(len(xy))
    xy = xy[order]
    tmap = build(fourier_features(xy, sigma_m=0.3), None, np.zeros(len(xy)),
                 MapParams(use_odometry=False))
    assert quality(tmap.positions, xy, 0.1, reflect=True).disparity < 0.02


def test_appearance_edges_follow_the_graph_and_updates_report_them():
    xy = serpentine(8, 6, 0.1)
    desc = fourier_features(xy, sigma_m=0.3)
    tmap = TopologicalMap(MapParams(use_odometry=False))
    edges: set[tuple[int, int]] = set()
    for t in range(len(xy)):
        up = tmap.update(desc[t], None, t)
        edges -= {tuple(p) for p in up.removed.tolist()}
        edges |= {(min(a, b), max(a, b)) for a, b in zip(up.springs.i, up.springs.j)}
    assert edges == {tuple(p) for p in tmap.edges.tolist()}


def test_a_log_without_odometry_maps_as_no_odometry():
    """The map decides by its data: frames without odometry build the appearance-only map,
    the same as use_odometry = false, node for node."""
    xy = serpentine(8, 5, 0.1)
    desc = fourier_features(xy, sigma_m=0.3)
    a = build(desc, None, headings_along(xy), MapParams())
    b = build(desc, None, headings_along(xy), MapParams(use_odometry=False))
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.edges, b.edges)


# -- parameters ----------------------------------------------------------------------------------

def test_map_sections_from_a_config_file(tmp_path):
    cfg = tmp_path / "m.toml"
    cfg.write_text("[map]\nuse_odometry = true\n[map.odometry]\nclosures = 2\n"
                   "[map.appearance]\nmax_k = 10\n")
    config = load_config(cfg)
    assert config.map.odometry.closures == 2 and config.map.appearance.max_k == 10
    assert config.map.appearance.min_k == AppearanceParams().min_k  # unset: the default
    cfg.write_text("[map.odometry]\nnope = 1\n")
    with pytest.raises(ConfigError, match="nope"):
        load_config(cfg)
    # the noise of the pose graph is learnt from the log: no setting for it
    cfg.write_text("[map.odometry]\nheading_noise_deg = 1.0\n")
    with pytest.raises(ConfigError, match="heading_noise_deg"):
        load_config(cfg)
    cfg.write_text("[map]\nmethod = 'other'\n")
    with pytest.raises(ConfigError, match="method"):
        load_config(cfg)
    with pytest.raises(ConfigError, match="unknown map parameters"):
        MapParams.from_dict({"loop_k": 1})


def test_a_range_closure_nearer_than_its_noise_holds_its_nodes_together_smoothly():
    """A range closure measured below its own noise is the range's likelihood in its limit,
    a zero-mean displacement: its cost is least with the two poses together and grows
    smoothly away from there (a range factor of a positive distance has a peak there, a cone
    Gauss-Newton cannot model); one measured farther is a range factor, least at its
    distance, whatever the direction."""
    import gtsam
    from appmap.mapping.posegraph import range_factor
    sigma = 0.02
    range_model = gtsam.noiseModel.Isotropic.Sigma(1, sigma)
    same_model = gtsam.noiseModel.Diagonal.Sigmas([sigma, sigma, 1e3])

    turn = -2.9   # the second pose faces nearly the other way, as a revisit may

    def cost(factor, dx, dy):
        values = gtsam.Values()
        values.insert(0, gtsam.Pose2(1.0, 2.0, 0.3))
        values.insert(1, gtsam.Pose2(1.0 + dx, 2.0 + dy, 0.3 + turn))
        return factor.error(values)

    near = range_factor(0, 1, 0.5 * sigma, turn, sigma, range_model, same_model)
    at = cost(near, 0.0, 0.0)
    assert at == pytest.approx(0.0, abs=1e-12)
    for eps in (1e-4, 1e-3):
        around = np.array([cost(near, eps * math.cos(a), eps * math.sin(a))
                           for a in np.linspace(0.0, 2 * math.pi, 8, endpoint=False)])
        # quadratic in the displacement: 0.5 (eps / sigma)^2 more in every direction
        assert np.allclose(around - at, 0.5 * (eps / sigma) ** 2, rtol=1e-6)
    far = range_factor(0, 1, 3 * sigma, turn, sigma, range_model, same_model)
    for a in (0.0, 1.0, 2.5):
        r = 3 * sigma
        assert cost(far, r * math.cos(a), r * math.sin(a)) == pytest.approx(0.0, abs=1e-12)
    assert cost(far, 0.0, 0.0) == pytest.approx(0.5 * 9.0)


# -- bearings of the range closures ----------------------------------------------------------

def _parallax_model(xy: np.ndarray, yaw: np.ndarray, gain: float = -0.4, noise: float = 0.002,
                    seed: int = 0):
    """``parallax_to(record, nodes)`` as SpectralVerifier.parallax_gathered measures it to
    first order: ``gain (dx, -dy)`` of the frame's displacement from each node in its own
    frame (``record`` is the frame's index), plus noise (radians)."""
    rng = np.random.default_rng(seed)

    def parallax(record, nodes):
        t = int(record)
        c, s = math.cos(yaw[t]), math.sin(yaw[t])
        d = xy[t] - xy[np.asarray(nodes)]
        dx, dy = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        return gain * np.stack([dx, -dy], axis=1) + noise * rng.normal(size=(len(d), 2))
    return parallax


def test_bearings_are_calibrated_on_the_odometrys_steps():
    """The parallax's gain and noise come from the consecutive pairs; a closure's bearing is
    the direction of its earlier node from the later one, with the noise over its range."""
    from appmap.mapping.posegraph import BEARING_LIMIT, bearings
    rng = np.random.default_rng(1)
    n, gain, noise = 40, -0.35, 0.003
    steps = np.zeros(n + 3, bool)
    steps[:n] = True
    rel = np.zeros((n + 3, 3))
    rel[:n, 0] = 0.1 + 0.01 * rng.normal(size=n)              # forward steps
    rel[:n, 2] = np.radians(2.0) * rng.normal(size=n)
    c, s = np.cos(rel[:, 2]), np.sin(rel[:, 2])
    dx, dy = c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]
    parallax = gain * np.stack([dx, -dy], axis=1) + noise * rng.normal(size=(n + 3, 2))
    # three closures: j 10 cm to t's left, 10 cm behind, and one too far to matter
    parallax[n] = gain * np.array([0.0, 0.1])                   # t is 10 cm right of j
    parallax[n + 1] = gain * np.array([0.1, 0.0])               # t is 10 cm ahead of j
    metres = np.full(n + 3, 0.1)
    metres[n + 2] = 1e-4
    out = bearings(parallax, rel, steps, metres)
    assert abs(math.degrees(out[n, 0]) - 90.0) < 1.0            # j on t's left
    assert abs(abs(math.degrees(out[n + 1, 0])) - 180.0) < 1.0  # j behind t
    assert out[n, 1] == pytest.approx(noise / (abs(gain) * 0.1), rel=0.3)
    assert np.isnan(out[n + 2]).all() and noise / (abs(gain) * 1e-4) > BEARING_LIMIT
    # too few steps to calibrate on: no bearings
    few = steps.copy()
    few[5:n] = False
    assert np.isnan(bearings(parallax, rel, few, metres)).all()


def test_bearings_fix_what_ranges_cannot_see_along_the_rows():
    """Odometry with 1 cm of noise in every step's length shifts the serpentine's rows along
    themselves, which a range to the next row barely sees (second order); the closures'
    bearings measure it. The map with them is better than with ranges alone, and than dead
    reckoning."""
    xy = serpentine(14, 8, 0.1)
    yaw = headings_along(xy)
    rng = np.random.default_rng(7)
    odom = odometry(xy, yaw, seed=7, walk_deg=0.3)
    # every step's length off by 1 cm (in the odometry frame, along the step)
    steps = np.diff(odom[:, :2], axis=0)
    lengths = np.hypot(steps[:, 0], steps[:, 1])
    steps *= (1.0 + 0.01 * rng.normal(size=len(steps)) / np.maximum(lengths, 1e-9))[:, None]
    odom[1:, :2] = odom[0, :2] + np.cumsum(steps, axis=0)
    desc = fourier_features(xy)
    rng_h = np.random.default_rng(8)

    def heading(orient, nodes):
        return np.array([yaw[int(orient)] - yaw[j] + math.radians(0.3) * rng_h.normal()
                         for j in nodes])

    def mapped(parallax):
        tmap = TopologicalMap(MapParams(), heading=heading, parallax=parallax)
        for t in range(len(xy)):
            tmap.update(desc[t], odom[t, :2], t * 200_000_000, odom[t, 2],
                        orientation=np.array(t), record=np.array(t))
        tmap.finish()
        return quality(tmap.positions, xy, 0.1), tmap
    alone, _ = mapped(None)
    with_bearings, tmap = mapped(_parallax_model(xy, yaw))
    graph = tmap.pose_graph
    m = graph._m
    assert (graph._range_on[:m] & np.isfinite(graph._bearing[:m, 0])).sum() >= 10
    dead = quality(odom[:, :2], xy, 0.1)
    assert with_bearings.disparity < 0.8 * alone.disparity
    assert with_bearings.disparity < dead.disparity


def test_a_new_chain_starts_at_its_own_frame():
    """``new_chain``: the frame's pose starts a chain (the one before is not linked to it), the
    frames after it stay on it; a frame without odometry is alone, and the next one with
    odometry steps on from the latest that had it (the odometry is a running pose)."""
    graph = PoseGraph(OdometryParams())
    near, near_d = np.zeros(0, np.int64), np.zeros(0)
    steps = [((0.1 * t, 0.0, 0.0), False) for t in range(4)] + [((0.4, 0.0, 0.0), True),
                                                                   ((0.5, 0.0, 0.0), False),
                                                                   (None, False),
                                                                   ((0.7, 0.0, 0.0), False)]
    for odom, new_chain in steps:
        graph.add(odom, None, None, near, near_d, None, new_chain=new_chain)
    assert graph._chain[: graph.n].tolist() == [0, 0, 0, 0, 4, 4, 6, 4]
    assert graph.odometry_pairs().tolist() == [[0, 1], [1, 2], [2, 3], [4, 5], [5, 7]]
    assert graph.poses[7, 0] - graph.poses[5, 0] == pytest.approx(0.2)   # 5 -> 7: 0.5 -> 0.7


def test_odometry_that_starts_late_still_maps_with_odometry(tmp_path):
    """A log whose first frames come before its first odometry sample, with a gap later: the
    pose graph all the same (before, the first frame decided the appearance-only map), each
    frame after a gap stepping on from the latest with odometry."""
    from appmap.image.camera import METADATA_NAME
    from appmap.log.replay import Replay
    from appmap.log.writer import LogWriter
    from appmap.mapping.quality import typical_step
    from appmap.process import run
    from recorders.sim.record import SimOptions, record_sim

    full = tmp_path / "hall.mcap"
    record_sim(SimOptions(set_name="hall", scene_seed=0), full)
    replay = Replay(full)
    late = tmp_path / "late.mcap"
    with LogWriter(late) as w:
        w.add_metadata(METADATA_NAME, replay.camera.to_metadata())
        for i, frame in enumerate(replay):
            w.write_image(frame.stamp_ns, np.asarray(frame.image))
            w.write_truth(frame.stamp_ns, frame.truth)
            if i not in (0, 1, 2, 40, 41, 80):
                w.write_odometry(frame.stamp_ns, frame.odom)
    result = run(late, load_config())
    assert result.pipeline.map.mode == "posegraph"
    said = [line for line in result.summary.lines if line.startswith("odometry: ")]
    # (frame 80's pose is interpolated between its neighbours' samples: five without)
    assert said and said[0].startswith("odometry: 5 frame(s) without it"), said
    truth = np.asarray(result.summary.truth_xy)
    quality = evaluate_map(result.summary.node_xy, truth, step=typical_step(truth))
    assert quality.disparity < 0.01       # the appearance-only map of these frames: 0.021
