"""The incremental topological map on synthetic drives with known ground truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import procrustes

from appmap.errors import ConfigError
from appmap.mapmetrics import evaluate_map
from appmap.spring import SpringParams, Springs, energy
from appmap.topomap import (
    InitLayout,
    MapParams,
    TopologicalMap,
    appearance_springs,
    build_batch,
    refine,
)

STEP_M = 0.5


def serpentine(nx: int, ny: int, step: float = STEP_M) -> np.ndarray:
    rows = []
    for iy in range(ny):
        xs = np.arange(nx) if iy % 2 == 0 else np.arange(nx)[::-1]
        rows.append(np.column_stack([xs * step, np.full(nx, iy * step)]))
    return np.vstack(rows)


def fourier_features(xy: np.ndarray, d: int = 896, sigma_m: float = 1.0, noise: float = 0.01,
                     seed: int = 0) -> np.ndarray:
    """Random Fourier features of the position plus noise: a smooth nonlinear descriptor whose
    distance grows about linearly near a point and saturates far away (seed Fig. 4). d = 896
    is the size of the working Fourier signature (56 rows x 16 harmonics)."""
    rng = np.random.default_rng(seed)
    w = rng.normal(0.0, 1.0 / sigma_m, (2, d))
    b = rng.uniform(0.0, 2 * math.pi, d)
    phi = math.sqrt(2.0 / d) * np.cos(xy @ w + b)
    return (phi + noise * rng.normal(size=phi.shape)).astype(np.float32)


def drifting_odometry(xy: np.ndarray, seed: int, length_noise: float = 0.03,
                      heading_noise_deg: float = 1.0, bias_deg_per_m: float = 3.0) -> np.ndarray:
    """Dead reckoning of the drive with step-length noise, heading noise and a heading bias."""
    rng = np.random.default_rng(seed)
    z = xy[:, 0] + 1j * xy[:, 1]
    dz = np.diff(z)
    heading = np.angle(dz)
    turn = np.angle(np.exp(1j * np.diff(np.concatenate([heading[:1], heading]))))
    length = np.abs(dz)
    psi = heading[0] + np.cumsum(turn + np.deg2rad(bias_deg_per_m) * length
                                 + np.deg2rad(heading_noise_deg) * rng.normal(size=dz.shape))
    steps = length * (1 + length_noise * rng.normal(size=dz.shape)) * np.exp(1j * psi)
    out = np.concatenate([[z[0]], z[0] + np.cumsum(steps)])
    return np.column_stack([out.real, out.imag])


def build(desc: np.ndarray, odom: np.ndarray | None, params: MapParams) -> TopologicalMap:
    tmap = TopologicalMap(params)
    for t in range(desc.shape[0]):
        update = tmap.update(desc[t], None if odom is None else odom[t], t * 100_000_000)
        assert update.node == t
    return tmap


def linear_descriptors(xy: np.ndarray, d: int = 16, seed: int = 0) -> np.ndarray:
    """Descriptors whose distances are exactly the metric distances."""
    basis = np.linalg.qr(np.random.default_rng(seed).normal(size=(d, 2)))[0].T
    return (xy @ basis).astype(np.float32)


# The heading bias is fitted in the global passes (16, the default: three on 48 nodes); without
# one the map is the dead reckoning, which this drift (3 deg/m) puts far off.
@pytest.mark.parametrize("global_period", [8, 16])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_map_with_drifting_odometry_recovers_the_grid(seed, global_period):
    xy = serpentine(6, 8)
    desc = fourier_features(xy, seed=seed)
    odom = drifting_odometry(xy, seed=seed + 100)
    dead_reckoning = evaluate_map(odom, xy, step=STEP_M)
    assert dead_reckoning.disparity > 0.03  # the drift is real
    tmap = build(desc, odom, MapParams(global_period=global_period))
    quality = evaluate_map(tmap.positions, xy, tmap.edges, STEP_M, allow_reflection=False)
    assert quality.disparity <= 0.005
    assert quality.neighbours >= 0.95
    assert quality.scale == pytest.approx(1.0, abs=0.1)  # metres, from the odometry
    assert not tmap.folded


# Longer rows and a larger heading random walk (0.5 deg/step at 0.5 m steps, plus 1 deg/m):
# a row a few degrees off puts its far end a step off its neighbour row, which no constant
# bias undoes. Measured after finish (seeds 0, 1, 2): the constant bias (heading_knot = 0)
# 0.0011 / 0.981, 0.0080 / 0.788, 0.0007 / 0.992; with the heading correction 0.0002 / 0.996,
# 0.0006 / 1.000, 0.0002 / 1.000.
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heading_correction_undoes_a_heading_random_walk(seed):
    xy = serpentine(24, 5)
    desc = fourier_features(xy, seed=seed)
    odom = drifting_odometry(xy, seed=seed + 200, length_noise=0.02, heading_noise_deg=0.5,
                             bias_deg_per_m=1.0)
    tmap = build(desc, odom, MapParams())
    tmap.finish()
    quality = evaluate_map(tmap.positions, xy, tmap.edges, STEP_M, allow_reflection=False)
    assert quality.disparity <= 0.002
    assert quality.neighbours >= 0.99
    if seed == 1:  # the constant bias alone falls short there
        constant = build(desc, odom, MapParams(heading_knot=0.0))
        constant.finish()
        quality = evaluate_map(constant.positions, xy, constant.edges, STEP_M,
                               allow_reflection=False)
        assert quality.disparity > 0.005 and quality.neighbours < 0.9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_appearance_only_map_is_roughly_right(seed):
    xy = serpentine(6, 8)
    desc = fourier_features(xy, seed=seed)
    tmap = build(desc, None, MapParams(use_odometry=False, global_period=16))
    # measured (after finish): disparity 0.003-0.007 and neighbours 0.97-1.00 over seeds 0-7
    # (d = 896); without landmarks 0.017-0.032 / 0.92-0.98; with geodesic springs at
    # insertion (the former map) 0.008-0.016 / 0.94-0.97. The seed's k = 8 direct springs give
    # 0.0007-0.0019 here, where distances are locally linear, but fail on real logs, whose
    # descriptor distances saturate (docs/mapping.md)
    tmap.finish()  # a no-op here: the 48th insertion ran a global pass
    quality = evaluate_map(tmap.positions, xy, tmap.edges, STEP_M)
    assert quality.disparity <= 0.012
    assert quality.neighbours >= 0.95
    assert np.all(np.isfinite(tmap.positions))


def test_descriptor_scale_does_not_matter():
    xy = serpentine(5, 4)
    desc = fourier_features(xy, d=64)
    params = MapParams(use_odometry=False, global_period=8)
    base = build(desc, None, params).positions
    for factor in (2.0 ** -10, 2.0 ** 10):
        scaled = build(desc * np.float32(factor), None, params).positions
        assert np.allclose(scaled / factor, base, rtol=1e-6, atol=1e-9 * np.abs(base).max())


def test_incremental_and_batch_agree_on_exact_distances():
    xy = serpentine(4, 5)
    desc = linear_descriptors(xy)
    # the seed's springs (k = 8 nearest at insertion, rest length the descriptor distance):
    # exact distances need no geodesic or landmark springs, whose rest lengths zigzag along
    # the graph and so overestimate straight-line distances a little
    params = MapParams(use_odometry=False, global_period=10, knn_graph=False, landmarks=0)
    incremental = build(desc, None, params).positions
    batch = build_batch(desc, params, init=InitLayout.PCA)
    assert procrustes(xy, incremental)[2] < 1e-8
    assert procrustes(xy, batch)[2] < 1e-8
    assert procrustes(incremental, batch)[2] < 1e-8
    # from a random start the batch map also converges on a small grid
    small = serpentine(3, 3)
    d_small = linear_descriptors(small)
    random_start = build_batch(d_small, MapParams(k=8, threshold=3.0), init=InitLayout.RANDOM,
                               seed=3)
    assert procrustes(small, random_start)[2] < 1e-6


def test_update_reports_what_it_did():
    xy = serpentine(4, 4)
    desc = linear_descriptors(xy)
    odom = xy + 0.01
    tmap = TopologicalMap(MapParams(global_period=5, global_growth=0.0, k=3))
    updates = [tmap.update(desc[t], odom[t], 1000 + t) for t in range(len(xy))]
    assert updates[0].node == 0 and len(updates[0].springs) == 0
    assert all(1 <= len(u.springs) <= 4 for u in updates[1:])
    # the odometry spring of each later node ties it to the previous one
    assert all(np.any(u.springs.is_vector & (u.springs.j == u.node - 1)) for u in updates[1:])
    assert [u.global_pass for u in updates].count(True) == 3  # after 5, 10 and 15 insertions
    assert updates[4].global_pass and not updates[3].global_pass
    assert all(u.energy.ndim == 1 and np.all(np.isfinite(u.energy)) for u in updates)
    assert tmap.positions.shape == (16, 2) and tmap.descriptors.shape == (16, 16)
    assert np.array_equal(tmap.stamps_ns, 1000 + np.arange(16))
    edges = tmap.edges
    assert edges.shape[1] == 2 and np.all(edges[:, 0] < edges[:, 1])
    with pytest.raises(ValueError):
        tmap.positions[0, 0] = 1.0  # read-only
    quality = evaluate_map(tmap.positions, xy, edges, STEP_M)
    assert quality.disparity < 1e-4


def test_odometry_can_be_ignored_or_missing():
    xy = serpentine(4, 4)
    desc = fourier_features(xy, d=64)
    odom = drifting_odometry(xy, seed=5)
    ignored = build(desc, odom, MapParams(use_odometry=False))
    appearance = build(desc, None, MapParams(use_odometry=False))
    assert np.array_equal(ignored.positions, appearance.positions)
    gappy = TopologicalMap(MapParams())
    for t in range(len(xy)):
        gappy.update(desc[t], None if t % 5 == 2 else odom[t], t)
    assert np.all(np.isfinite(gappy.positions))


def drive_with_yaw(xy: np.ndarray, seed: int, bias_deg_per_m: float = 3.0,
                   length_noise: float = 0.03, yaw_noise_deg: float = 0.2
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True yaw per node (the robot turns on a node, then drives to the next) and the wheel
    odometry of the drive (xy and yaw) integrated as the simulator does: each step driven
    along the odometry yaw, which drifts by the heading bias per metre and by yaw noise."""
    rng = np.random.default_rng(seed)
    z = xy[:, 0] + 1j * xy[:, 1]
    dz = np.diff(z)
    yaw = np.angle(np.append(dz, dz[-1]))  # true yaw at each node
    length = np.abs(dz)
    drift = np.concatenate([[0.0], np.cumsum(np.deg2rad(bias_deg_per_m) * length
                                              + np.deg2rad(yaw_noise_deg)
                                              * rng.normal(size=dz.shape))])
    odom_yaw = yaw - yaw[0] + drift  # the odometry frame starts at the first pose
    steps = length * (1 + length_noise * rng.normal(size=dz.shape)) * np.exp(1j * odom_yaw[:-1])
    odom = np.concatenate([[0j], np.cumsum(steps)])
    return yaw, np.column_stack([odom.real, odom.imag]), odom_yaw


@pytest.mark.parametrize("seed", [0, 1])
def test_headings_are_the_yaw_in_the_map_frame(seed):
    """With a heading bias of 3 deg/m the raw odometry yaw is tens of degrees off by the end
    of the drive; the map's headings (odometry yaw less the fitted bias over the travel) are
    the true yaw turned by the map's rotation, as the node positions are."""
    xy = serpentine(6, 8)
    desc = fourier_features(xy, seed=seed)
    yaw, odom, odom_yaw = drive_with_yaw(xy, seed=seed + 100)
    tmap = TopologicalMap(MapParams())
    for t in range(len(xy)):
        tmap.update(desc[t], odom[t], t, odom_yaw=float(odom_yaw[t]))
    tmap.finish()
    headings = tmap.headings
    assert headings.shape == (len(xy),) and headings.dtype == np.float64
    assert np.all(np.abs(headings) <= math.pi)
    assert [tmap.heading(i) for i in range(len(xy))] == headings.tolist()  # one at a time
    with pytest.raises(ValueError):
        headings[0] = 0.0  # read-only
    # the map's rotation onto the truth (rigid, from the node positions alone)
    a = tmap.positions - tmap.positions.mean(axis=0)
    b = xy - xy.mean(axis=0)
    turn = np.angle(np.vdot(a[:, 0] + 1j * a[:, 1], b[:, 0] + 1j * b[:, 1]))

    def error_deg(h):
        return np.degrees(np.angle(np.exp(1j * (h + turn - yaw))))

    # measured: within 1.1-2.7 and 2.4-3.7 deg (seeds 0, 1), about as one step's worth of
    # bias (the correction of a step's heading lags its drift by a step) plus the yaw noise
    error = error_deg(headings)
    assert np.abs(error).max() < 4.5 and np.ptp(error) < 2.5
    assert np.abs(error_deg(odom_yaw + yaw[0])).max() > 30.0  # the raw odometry yaw is far off


def test_headings_unknown_without_odometry_yaw():
    xy = serpentine(4, 4)
    desc = fourier_features(xy, d=64)
    yaw, odom, odom_yaw = drive_with_yaw(xy, seed=5)
    for tmap in (build(desc, None, MapParams(use_odometry=False)),  # appearance only
                 build(desc, odom, MapParams(use_odometry=False)),  # odometry ignored
                 build(desc, odom, MapParams())):  # odometry but no yaw given
        assert tmap.headings.shape == (len(xy),) and np.all(np.isnan(tmap.headings))
    gappy = TopologicalMap(MapParams())
    for t in range(len(xy)):
        gappy.update(desc[t], None if t % 5 == 2 else odom[t], t, odom_yaw=float(odom_yaw[t]))
    known = np.isfinite(gappy.headings)
    assert np.array_equal(known, np.arange(len(xy)) % 5 != 2)
    assert TopologicalMap().headings.shape == (0,)


def test_no_nan_on_hostile_input():
    rng = np.random.default_rng(0)
    tmap = TopologicalMap(MapParams(global_period=10))
    same = rng.normal(size=32).astype(np.float32)
    for t in range(40):
        if t < 10:
            desc = same  # the robot stands still: identical images
        else:
            desc = rng.normal(size=32).astype(np.float32) * 10 ** rng.uniform(-3, 3)
        odom = np.array([0.0, 0.0]) if t < 15 else rng.normal(size=2) * 100
        update = tmap.update(desc, odom, t)
        assert np.all(np.isfinite(update.energy))
    assert np.all(np.isfinite(tmap.positions))
    # a much too large step everywhere, without the stability cap
    wild = SpringParams(xi=50.0, s_tot=200)
    tmap = TopologicalMap(MapParams(use_odometry=False, place=wild, local=wild, whole=wild,
                                    global_period=5))
    xy = serpentine(4, 4)
    for t, desc in enumerate(fourier_features(xy, d=64)):
        tmap.update(desc, None, t)
    assert np.all(np.isfinite(tmap.positions))
    with pytest.raises(ValueError):
        tmap.update(np.zeros(5, np.float32), None, 99)  # wrong size
    with pytest.raises(ValueError):
        tmap.update(np.full(64, np.nan, np.float32), None, 99)


def test_refine_does_not_raise_the_potential():
    xy = serpentine(5, 5)
    desc = fourier_features(xy, d=128)
    springs = appearance_springs(desc, MapParams())
    start = build_batch(desc, MapParams(), init=InitLayout.PCA)
    polished = refine(start, springs)
    assert np.all(np.isfinite(polished))
    assert energy(polished, None, springs) <= energy(start, None, springs) + 1e-12
    fixed = np.zeros(len(xy), bool)
    fixed[:3] = True
    held = refine(start + 0.1, springs, fixed=fixed)
    assert np.array_equal(held[:3], start[:3] + 0.1)


def test_refine_solves_vector_springs_exactly():
    truth = np.cumsum(np.random.default_rng(4).normal(size=(12, 2)), axis=0)
    i, j = np.arange(1, 12), np.arange(11)
    springs = Springs.vector(i, j, truth[i] - truth[j], 1.0)
    fixed = np.zeros(12, bool)
    fixed[0] = True
    out = refine(np.vstack([truth[:1], np.zeros((11, 2))]), springs, fixed=fixed)
    assert np.allclose(out, truth, atol=1e-6)


def test_params_from_plain_values():
    params = MapParams.from_dict({"k": 5, "law": "gaussian", "threshold_mode": "absolute",
                                  "whole": {"xi": 0.2, "s_tot": 50, "law": "constant"}})
    assert params.k == 5 and params.law.value == "gaussian"
    assert params.whole.xi == 0.2 and params.whole.s_tot == 50
    with pytest.raises(ConfigError):
        MapParams.from_dict({"nope": 1})
    with pytest.raises(ConfigError):
        MapParams(k=0)
    with pytest.raises(ConfigError):
        MapParams.from_dict({"whole": {"bogus": 1}})
    with pytest.raises(ConfigError):
        MapParams(loop_floor=-1)
    with pytest.raises(ConfigError):
        MapParams(loop_lift=-1)
    with pytest.raises(ConfigError):
        MapParams(lift_margin=float("nan"))
    with pytest.raises(ConfigError):
        MapParams(landmarks=2)
    for bad in ({"heading_knot": -1.0}, {"heading_knot": math.inf}, {"heading_walk": 0.0},
                {"heading_scale": float("nan")}):
        with pytest.raises(ConfigError):
            MapParams(**bad)


def test_knn_graph_is_the_symmetric_nearest_neighbour_graph_of_all_nodes():
    from appmap.pipeline import _EdgeSet
    rng = np.random.default_rng(4)
    xy = rng.uniform(0.0, 3.0, (80, 2))
    desc = fourier_features(xy, seed=4)
    params = MapParams(use_odometry=False, threshold=math.inf,
                       threshold_mode="absolute", short_k=4)
    tmap = TopologicalMap(params)
    tracked = _EdgeSet()  # what the pipeline keeps for the viewer
    removed = 0
    for t, d in enumerate(desc):
        update = tmap.update(d, None, t)
        tracked.remove(update.removed)
        tracked.add(update.springs.i, update.springs.j)
        removed += update.removed.shape[0]
    d64 = desc.astype(np.float64)
    dist = np.linalg.norm(d64[:, None] - d64[None], axis=2)
    nearest = np.argsort(dist + np.diag(np.full(len(xy), np.inf)), axis=1)[:, :4]
    expected = {(min(i, int(j)), max(i, int(j))) for i, row in enumerate(nearest) for j in row}
    # the springs that first tied each node to the map stay (they keep the graph connected)
    anchors = {(int(np.argmin(dist[t, :t])), t) for t in range(1, len(xy))}
    got = {tuple(map(int, e)) for e in tmap.edges}
    assert expected <= got <= expected | anchors
    assert removed > 0  # nodes inserted early lost springs to what later became farther
    assert got == {tuple(map(int, e)) for e in tracked.pairs}
    assert got == {(min(i, j), max(i, j)) for i, j in zip(tmap.springs.i.tolist(),
                                                            tmap.springs.j.tolist())}


def test_landmark_layout_escapes_what_local_relaxation_keeps():
    xy = serpentine(6, 8)
    desc = fourier_features(xy, seed=1)
    scores = {}
    for landmarks in (0, 32):
        tmap = build(desc, None, MapParams(use_odometry=False, landmarks=landmarks))
        tmap.finish()
        scores[landmarks] = evaluate_map(tmap.positions, xy, tmap.edges, STEP_M).disparity
        springs = tmap.landmark_springs
        if landmarks:
            assert springs.i.shape[0] > 0 and np.all(np.isfinite(springs.rest))
            assert set(springs.j.tolist()) <= set(range(len(xy)))
        else:
            assert springs.i.shape[0] == 0
    # measured 0.0049 against 0.0218
    assert scores[32] < 0.5 * scores[0]


def test_finish_runs_one_last_global_pass():
    xy = serpentine(4, 5)
    tmap = build(fourier_features(xy), None, MapParams(use_odometry=False, global_period=16))
    update = tmap.finish()
    assert update is not None and update.global_pass and update.node == len(xy) - 1
    assert tmap.finish() is None  # nothing inserted since
    assert TopologicalMap().finish() is None


def test_knn_graph_stays_connected_under_a_tight_threshold():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    rng = np.random.default_rng(7)
    xy = rng.uniform(0.0, 3.0, (120, 2))
    tmap = build(fourier_features(xy, seed=7), None,
                 MapParams(use_odometry=False, threshold=1.0))  # below most 4th neighbours
    e = tmap.edges
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(xy), len(xy)))
    assert connected_components(graph, directed=False)[0] == 1
    assert np.all(np.isfinite(tmap.positions))
