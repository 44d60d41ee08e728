"""Touch on segments: masks fused into persistent segments (association, label fusion, merging); the drag
model against simulation; the segment update against exact enumeration and quadrature; touch evidence
that later frames cannot wash out."""
import itertools
import math
from functools import lru_cache

import numpy as np
import pytest

from fusion import SemanticMap
from fusion.segments import MERGE_VOTES, fuse_label, voxel_segments
from helpers import world_points
from inference.library import default_library, heldout_samples
from inference.touch import (TouchModel, agreement, drag_log_evidence, drag_statistics, lag1_correlation,
                             mean_variance_factor, means_log_evidence, segment_posterior, spread_dof,
                             surface_log_evidence)

LIB = default_library()
MODEL = TouchModel.from_library(LIB)


def ar1(rng: np.random.Generator, n: int, mu: float, sigma: float, rho: float, size: int) -> np.ndarray:
    """``size`` stationary AR(1) drags of ``n`` samples."""
    x = np.empty((size, n))
    x[:, 0] = rng.normal(0.0, sigma, size)
    for t in range(1, n):
        x[:, t] = rho * x[:, t - 1] + rng.normal(0.0, sigma * math.sqrt(1 - rho * rho), size)
    return mu + x


# -- the drag model --------------------------------------------------------------------------------------

@pytest.mark.parametrize("rho", [0.0, 0.5, 0.83])
def test_mean_and_spread_of_a_correlated_drag_match_simulation(rho):
    rng = np.random.default_rng(1)
    n, sigma = 20, 0.05
    drags = ar1(rng, n, 0.4, sigma, rho, 40000)
    f = mean_variance_factor(rho, n)
    assert np.var(drags.mean(axis=1)) / sigma ** 2 == pytest.approx(f, rel=0.03)
    assert np.mean(drags.var(axis=1, ddof=1)) / sigma ** 2 == pytest.approx(n * (1 - f) / (n - 1), rel=0.03)
    # log s^2 has the spread the model gives it (2 / nu, Bartlett's nu): close for weak correlation, and
    # never narrower than simulated (a narrower model would overstate what a drag's spread says)
    spread = np.var(np.log(drags.var(axis=1, ddof=1)))
    if rho <= 0.5:
        assert spread == pytest.approx(2 / spread_dof(rho, n), rel=0.15)
    assert 2 / spread_dof(rho, n) >= 0.9 * spread


def test_drag_correlation_is_estimated_from_the_fit_blocks_and_agrees_with_the_held_out():
    held = lag1_correlation([r for m in LIB.materials if m.measured for r in heldout_samples(m.name)])
    assert 0.6 < MODEL.rho < 0.95 and abs(MODEL.rho - held) < 0.05


def test_the_mean_term_is_the_spot_mean_integrated_out():
    """With the class statistics known (many drags), p(m | j) = integral of N(m; mu, sigma^2 f)
    N(mu; a, tau^2 + T^2) d mu, by quadrature (one sample: no spread term); estimated from few drags it is a
    Student-t, still a density in m."""
    known = TouchModel(MODEL.a, MODEL.tau2, MODEL.shared, MODEL.sigma2, MODEL.omega2, np.full(LIB.k, 1e9),
                       MODEL.rho)
    mu = np.linspace(-1.0, 2.0, 300001)
    dmu = mu[1] - mu[0]
    for psi in ([0.31], [0.55], [0.9]):
        got = drag_log_evidence(np.array(psi), known)
        f = mean_variance_factor(MODEL.rho, 1)
        for j in range(LIB.k):
            s2, t2 = MODEL.sigma2[j] * f, MODEL.tau2[j] + MODEL.shared[j]
            integrand = (np.exp(-0.5 * (psi[0] - mu) ** 2 / s2) / math.sqrt(2 * math.pi * s2)
                         * np.exp(-0.5 * (mu - MODEL.a[j]) ** 2 / t2) / math.sqrt(2 * math.pi * t2))
            assert got[j] == pytest.approx(math.log(integrand.sum() * dmu), rel=1e-6, abs=1e-5)
    m = np.linspace(-20.0, 20.0, 400001)
    density = np.exp([drag_log_evidence(np.array([x]), MODEL) for x in m[::100]])  # (4001, k)
    np.testing.assert_allclose(density.sum(axis=0) * (m[100] - m[0]), 1.0, atol=0.01)


def test_the_joint_mean_term_is_the_shared_level_and_the_spots_integrated_out():
    """p(m_1..m_3 | j) for three drags of one surface (of 20, 5 and 1 samples): with the class statistics known
    (many drags: each spot's t a normal) the Gaussian of covariance diag(tau^2 + sigma^2 f_d) + T^2 1 1^T, in
    closed form; estimated from B drags, the mean over levels M ~ N(a, T^2) drawn at random of the product of
    the spots' Student-t densities (Monte Carlo). The joint is not the product of the drags' own densities."""
    means, ns = np.array([0.33, 0.37, 0.41]), np.array([20, 5, 1])
    f = np.array([mean_variance_factor(MODEL.rho, int(n)) for n in ns])
    known = TouchModel(MODEL.a, MODEL.tau2, MODEL.shared, MODEL.sigma2, MODEL.omega2, np.full(LIB.k, 1e9),
                       MODEL.rho)
    got = means_log_evidence(means, ns, known)
    for j in range(LIB.k):
        cov = np.diag(MODEL.tau2[j] + MODEL.sigma2[j] * f) + MODEL.shared[j]
        r = means - MODEL.a[j]
        expect = -0.5 * (3 * math.log(2 * math.pi) + np.linalg.slogdet(cov)[1] + r @ np.linalg.solve(cov, r))
        assert got[j] == pytest.approx(expect, rel=1e-5, abs=1e-4)
    got = means_log_evidence(means, ns, MODEL)
    rng = np.random.default_rng(7)
    for j in range(LIB.k):
        nu = MODEL.blocks[j] - 1
        level = rng.normal(MODEL.a[j], math.sqrt(MODEL.shared[j]), 400000)
        log_t = 0.0
        for m, v in zip(means, MODEL.tau2[j] + MODEL.sigma2[j] * f):
            log_t = log_t + (math.lgamma((nu + 1) / 2) - math.lgamma(nu / 2) - 0.5 * math.log(nu * math.pi * v)
                             - (nu + 1) / 2 * np.log1p((m - level) ** 2 / (nu * v)))
        assert got[j] == pytest.approx(math.log(np.mean(np.exp(log_t))), abs=0.02)
    independent = sum(means_log_evidence(means[i:i + 1], ns[i:i + 1], MODEL) for i in range(3))
    wall = LIB.index("painted_wall")
    assert got[wall] > independent[wall] + 1.0  # the wall's uncertain level counted once, not three times


def test_a_surface_s_evidence_is_its_joint_mean_term_and_each_drag_s_spread():
    rng = np.random.default_rng(6)
    drags = [ar1(rng, 20, 0.4, 0.04, MODEL.rho, 1)[0], ar1(rng, 12, 0.45, 0.04, MODEL.rho, 1)[0]]
    stats = [drag_statistics(d) for d in drags]
    log_z = np.array([drag_log_evidence(d, MODEL) for d in drags])
    got = surface_log_evidence([s[0] for s in stats], [s[2] for s in stats], log_z, MODEL)
    spreads = sum(drag_log_evidence(d, MODEL) - means_log_evidence(np.array([s[0]]), np.array([s[2]]), MODEL)
                  for d, s in zip(drags, stats))
    np.testing.assert_allclose(got, means_log_evidence(np.array([s[0] for s in stats]),
                                                       np.array([s[2] for s in stats]), MODEL) + spreads)
    np.testing.assert_allclose(surface_log_evidence([stats[0][0]], [20], log_z[:1], MODEL), log_z[0])
    # drags loaded from a map saved before their means were kept: each counts on its own
    np.testing.assert_allclose(surface_log_evidence([np.nan, np.nan], [0, 0], log_z, MODEL), log_z.sum(axis=0))


def calibration_error(rho_model: float, rng: np.random.Generator, trials: int = 3000) -> float:
    """Drags simulated from the model's own classes (one level per surface, spot means around it, AR(1) at the
    model's rho): the largest gap, over bins of the predicted probability of the top class, between
    prediction and frequency."""
    model = TouchModel(MODEL.a, MODEL.tau2, MODEL.shared, MODEL.sigma2, np.zeros(LIB.k), np.full(LIB.k, 1e6),
                       rho_model)
    k = LIB.k
    prior = np.full(k, 1.0 / k)
    pred, hit = [], []
    for _ in range(trials):
        z = rng.integers(k)
        level = rng.normal(MODEL.a[z], math.sqrt(MODEL.shared[z]))
        drags = [ar1(rng, 20, rng.normal(level, math.sqrt(MODEL.tau2[z])), math.sqrt(MODEL.sigma2[z]), MODEL.rho,
                     1)[0] for _ in range(2)]  # two drags at two spots
        log_l = surface_log_evidence([d.mean() for d in drags], [20, 20],
                                     [drag_log_evidence(d, model) for d in drags], model)
        q = segment_posterior(prior, log_l)
        pred.append(q.max())
        hit.append(q.argmax() == z)
    pred, hit = np.array(pred), np.array(hit)
    edges = np.quantile(pred, np.linspace(0, 1, 6))
    gaps = [abs(pred[(pred >= lo) & (pred <= hi)].mean() - hit[(pred >= lo) & (pred <= hi)].mean())
            for lo, hi in zip(edges[:-1], edges[1:])]
    return max(gaps)


def test_the_correlated_drag_model_is_calibrated_and_counting_samples_as_independent_is_not():
    correlated = calibration_error(MODEL.rho, np.random.default_rng(3))
    independent = calibration_error(0.0, np.random.default_rng(3))
    assert correlated < 0.08, correlated
    assert independent > correlated + 0.05, (independent, correlated)


# -- the segment update -------------------------------------------------------------------------------------

def test_agreement_equals_exact_enumeration_of_class_assignments():
    rng = np.random.default_rng(4)
    k, m = 4, 3
    prior = rng.dirichlet(np.ones(k))
    log_z = rng.normal(0, 3, (m, k))
    together = log_z.sum(axis=0) + rng.normal(0, 1, k)  # the drags' joint evidence under each class
    shared = sum(prior[j] * math.exp(together[j]) for j in range(k))
    separate = sum(math.prod(prior[z] * math.exp(log_z[d, z]) for d, z in enumerate(zs))
                   for zs in itertools.product(range(k), repeat=m))  # every assignment of a class per drag
    assert agreement(prior, together, log_z) == pytest.approx(math.log(shared / separate), abs=1e-9)
    assert agreement(prior, log_z[0], log_z[:1]) == pytest.approx(0.0, abs=1e-12)


def test_segment_posterior_is_bayes_rule_over_the_shared_class():
    rng = np.random.default_rng(5)
    p = rng.dirichlet(np.ones(LIB.k), size=7)
    drags = [0.2 + 0.01 * np.sin(np.arange(20)), 0.21 + 0.01 * np.cos(np.arange(20))]
    log_l = sum(drag_log_evidence(d, MODEL) for d in drags)
    q = segment_posterior(p, log_l)
    expect = p * np.exp(log_l - log_l.max())
    np.testing.assert_allclose(q, expect / expect.sum(axis=1, keepdims=True), rtol=1e-9)
    assert (q.argmax(axis=1) == LIB.index("ice")).all()


def test_a_touched_surface_takes_one_belief_so_no_voxel_of_it_vetoes_its_drags():
    """A surface shares one class: its voxels start from the surface's vision belief (the mean eq. (5) belief
    recorded with its first drag), not each from its own, so a voxel whose own belief puts the true class far
    below a look-alike's (vision's minority classes vary by orders of magnitude) cannot hold out against
    drags that agree; a voxel of another surface keeps its own belief."""
    from fusion.segments import Segments, surface_key

    ice, wall, floor = LIB.index("ice"), LIB.index("painted_wall"), LIB.index("flooring")
    p = np.full((3, LIB.k), 0.01)
    p[:, floor] = 0.8
    p[1, ice], p[1, wall] = 1e-4, 0.06  # one voxel of the surface whose own belief favours the wall 600:1
    p /= p.sum(axis=1, keepdims=True)
    segment, points = np.array([4, 4, 9]), np.zeros((3, 3))
    log_l = np.full(LIB.k, -30.0)
    log_l[ice], log_l[wall] = 0.0, -3.6  # three agreeing ice drags: 3.6 nats for ice over painted wall
    table = Segments(LIB.k, MODEL)
    table.new_ids(9)
    prior = p[:2].mean(axis=0)
    table.add_drag(4, floor, np.ones(3), 0.02, log_l, prior, 0.19, 1)
    keys, surface_log, surface_prior, *_ = table.touch_tables()
    assert keys.tolist() == [surface_key(np.array([4]), np.array([floor]))[0]]
    np.testing.assert_array_equal(surface_prior[0], prior)
    q = table.posterior(p, segment, points)
    expect = segment_posterior(prior, surface_log[0])
    np.testing.assert_allclose(q[:2], [expect, expect], rtol=1e-12)
    assert (q[:2].argmax(axis=1) == ice).all()
    assert segment_posterior(p[1], surface_log[0]).argmax() == wall  # each voxel from its own: a veto
    np.testing.assert_array_equal(q[2], p[2])  # another surface: untouched


def test_label_fusion_rule():
    ids, conf = fuse_label(np.array([0, 3, 3, 3]), np.array([0.0, 2.0, 1.0, 10.0]), np.array([5, 3, 4, 4]))
    assert ids.tolist() == [5, 3, 4, 3] and conf.tolist() == [1.0, 3.0, 1.0, 9.0]


# -- segments in the map -------------------------------------------------------------------------------------

@lru_cache(maxsize=None)
def board(frames: int = 12):
    from scenes import make_scene

    seq = make_scene("board", noise=False, frames=frames, width=160, height=120)
    return seq, tuple(seq.frames)


def world_x(frame, intr) -> np.ndarray:
    return world_points(frame, intr)[..., 0]


def object_segments(m: SemanticMap, seq) -> dict[int, np.ndarray]:
    """Ground-truth object -> the root segments of the mesh vertices on it."""
    mesh = m.extract_mesh()
    _, inst, dist = seq.scene.closest(mesh.vertices)
    near = dist < 0.02
    return {int(i): mesh.properties["segment"][near & (inst == i)] for i in np.unique(inst[near])}


def test_each_object_becomes_one_segment_of_its_own():
    seq, frames = board()
    m = SemanticMap(LIB, voxel_size=0.02)
    for f in frames:
        m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose, instances=f.instances)
    main = {}
    for obj, segs in object_segments(m, seq).items():
        top = np.bincount(segs).argmax()
        assert top > 0 and np.mean(segs == top) >= 0.9, obj
        main[obj] = top
    assert len(set(main.values())) == len(main)  # no two objects share a segment


def test_a_mask_over_pieces_of_three_segments_takes_the_largest_instead_of_starting_a_fourth():
    """A mask model that cuts one surface differently every frame gives masks over parts of several segments
    with no majority: each such mask used to start a new segment (the board scene at 640x480 with full-size
    masks ended in 47 segments, the grass floor in some 40 pieces)."""
    from fusion.segments import Segments

    table = Segments(LIB.k, MODEL)
    a, b, c, d = table.new_ids(4).tolist()
    segment = np.repeat([a, b, c, 0], [40, 35, 25, 30])  # 100 labelled voxels in view, 30 not yet
    mapping = table.associate(np.full(len(segment), 7), segment)
    assert mapping == {7: a} and len(table.parent) == 5  # no new segment
    spread = table.associate(np.full(10, 8), np.repeat([a, b, c, d, 0], [2, 2, 2, 2, 2]))  # a quarter each
    assert spread[8] not in (a, b, c, d) and len(table.parent) == 6  # no segment speaks for it: a new one


def test_masks_that_keep_covering_two_segments_merge_them():
    """The board's mask is split in two (by world x) for six frames, so each half's voxels hold their own
    segment with confidence; then the whole board's masks cover both, each votes for merging them, and
    MERGE_VOTES votes merge them before the halves' voxels would have been relabelled one by one."""
    seq, frames = board(6 + MERGE_VOTES)
    wood = next(o["id"] for o in seq.instances if o["name"] == "wooden board")
    m = SemanticMap(LIB, voxel_size=0.02, pixel_stride=1)  # every voxel sampled in every frame
    for i, f in enumerate(frames):
        inst = f.instances.astype(np.int64)
        if i < 6:
            inst[(inst == wood) & (world_x(f, seq.intrinsics) > 0.0)] = 99
        m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose, instances=inst)
        if i == 5:
            split = np.unique(object_segments(m, seq)[wood])
            assert len(split[split > 0]) >= 2
    merged = [(i, int(p)) for i, p in enumerate(m.segments.parent) if int(p) != i]
    assert len(merged) == 1
    segs = object_segments(m, seq)[wood]
    assert np.mean(segs == np.bincount(segs).argmax()) >= 0.85  # the rest: the floor's, at the board's rim


def test_masks_over_two_segments_that_look_like_different_classes_do_not_merge_them():
    """A mask model that misses an object in some frames gives its voxels to the mask of the floor it stands
    on; those masks vote to merge the two. Vision sees the object as another class than the floor, summed over
    the voting frames (a frame that sees a sliver of the object with the floor's look does not decide)."""
    from fusion.segments import Segments

    def votes(looks_b: list[tuple[int, int]]) -> Segments:
        table = Segments(LIB.k, MODEL)
        a, b = table.new_ids(2).tolist()
        for n_b, look_b in looks_b:
            segment = np.repeat([a, b], [100, n_b])
            look = np.repeat([3, look_b], [100, n_b])
            table.associate(np.full(len(segment), 7), segment, lambda i: look[i])
        return table

    assert votes([(50, 3)] * MERGE_VOTES).resolve(np.array([2]))[0] == 1  # alike: merged
    assert votes([(50, 5)] * MERGE_VOTES).resolve(np.array([2]))[0] == 2  # another class: kept apart
    slivers = [(50, 5), (50, 5)] + [(2, 3)] * (MERGE_VOTES - 2)  # then frames that see 2 voxels of its rim
    table = votes(slivers)
    assert table.votes[(1, 2)] == MERGE_VOTES and table.resolve(np.array([2]))[0] == 2
    loaded = Segments.from_arrays(LIB.k, table.to_arrays(), MODEL)
    assert np.array_equal(loaded.vote_looks[(1, 2)], table.vote_looks[(1, 2)])


def test_a_map_keeps_apart_two_halves_that_look_like_different_classes():
    """The merge test's board, its x > 0 half labelled rocks in every frame: the whole board's masks vote as
    before, and the map (through ``fuse_majority``'s looks) does not merge the halves' segments."""
    seq, frames = board(6 + MERGE_VOTES)
    wood, rocks = LIB.index("wood"), LIB.index("rocks")
    board_id = next(o["id"] for o in seq.instances if o["name"] == "wooden board")
    m = SemanticMap(LIB, voxel_size=0.02, pixel_stride=1)
    for i, f in enumerate(frames):
        inst = f.instances.astype(np.int64)
        half = (inst == board_id) & (world_x(f, seq.intrinsics) > 0.0)
        if i < 6:
            inst[half] = 99
        labels = f.labels.copy()
        labels[half & (labels == wood)] = rocks
        m.integrate(f.depth, f.color, labels, seq.intrinsics, f.pose, instances=inst)
    assert any(n >= MERGE_VOTES for n in m.segments.votes.values())
    assert np.array_equal(m.segments.parent, np.arange(len(m.segments.parent)))  # no merge


# -- touch that corrects segments and persists ----------------------------------------------------------------

def camouflaged_board(m: SemanticMap, frames, seq, repeat: int = 1) -> None:
    """The board's label images say rocks (how the camera is fooled)."""
    wood, rocks = LIB.index("wood"), LIB.index("rocks")
    for f in list(frames) * repeat:
        labels = f.labels.copy()
        labels[labels == wood] = rocks
        m.integrate(f.depth, f.color, labels, seq.intrinsics, f.pose, instances=f.instances)


def board_share(m: SemanticMap, seq, name: str) -> float:
    mesh = m.extract_mesh()
    mat, inst, dist = seq.scene.closest(mesh.vertices)
    wood = next(o["id"] for o in seq.instances if o["name"] == "wooden board")
    sel = (inst == wood) & (dist < 0.02)
    return float(np.mean(mesh.properties["label"][sel] == LIB.index(name)))


def fooled_board() -> tuple[SemanticMap, object, int, np.ndarray]:
    """The board scene mapped with the board seen as rocks: (map, sequence, the board's segment, its voxels)."""
    seq, frames = board()
    m = SemanticMap(LIB, voxel_size=0.02)
    camouflaged_board(m, frames, seq)
    seg, _, voxels = voxel_segments(m)
    wood_id = next(o["id"] for o in seq.instances if o["name"] == "wooden board")
    segment = int(np.bincount(object_segments(m, seq)[wood_id]).argmax())
    return m, seq, segment, voxels[seg == segment]


def test_three_drags_correct_the_whole_board_and_later_frames_do_not_wash_it_out():
    seq, frames = board()
    m = SemanticMap(LIB, voxel_size=0.02)
    camouflaged_board(m, frames, seq)
    assert board_share(m, seq, "rocks") > 0.9
    seg, flat, voxels = voxel_segments(m)
    wood_id = next(o["id"] for o in seq.instances if o["name"] == "wooden board")
    on_board = object_segments(m, seq)[wood_id]
    segment = int(np.bincount(on_board).argmax())
    rng = np.random.default_rng(0)
    runs = [r for r in heldout_samples("wood") if len(r) >= 20]
    candidates = voxels[seg == segment]
    for v in candidates[rng.choice(len(candidates), 3, replace=False)]:
        r = m.probe_point(v * 0.02, runs[int(rng.integers(len(runs)))][:20])
        assert r.hit and r.segment == segment and r.mode == "segment"
    assert board_share(m, seq, "wood") >= 0.9
    camouflaged_board(m, frames[:1], seq, repeat=50)  # 50 more frames of the same view, still fooled
    assert board_share(m, seq, "wood") >= 0.9


def test_a_saved_map_keeps_its_drags_statistics_and_an_older_map_counts_each_drag_alone(tmp_path):
    """Each drag's mean and sample count travel in map.npz, so a reloaded map gives its surfaces the same joint
    evidence; a map saved before they were kept loads with each drag's evidence on its own; a drag's mean
    without a count, or a count of 0 with a mean, is a damaged file."""
    import json

    from fusion.store import load_map, save_map
    from inference.errors import InputError

    m, seq, segment, candidates = fooled_board()
    runs = [r for r in heldout_samples("wood") if len(r) >= 20]
    for v, run in zip(candidates[[0, len(candidates) // 2]], runs):
        assert m.probe_point(v * 0.02, run[:20]).mode == "segment"
    table = m.segments
    loaded = load_map(save_map(m, tmp_path / "map.npz")).segments
    np.testing.assert_array_equal(loaded.drag_mean, table.drag_mean)
    np.testing.assert_array_equal(loaded.drag_n, [20, 20])
    (key, together), = table.surface_evidence().items()
    np.testing.assert_allclose(loaded.surface_evidence()[key], together)
    assert not np.allclose(together, table.drag_log_z.sum(axis=0))
    with np.load(tmp_path / "map.npz") as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(tmp_path / "old.npz", **{k: v for k, v in arrays.items() if k not in ("drag_mean", "drag_n")})
    old = load_map(tmp_path / "old.npz").segments
    assert np.isnan(old.drag_mean).all()
    np.testing.assert_allclose(old.surface_evidence()[key], table.drag_log_z.sum(axis=0))
    for name, bad in (("drag_n", {"drag_n": np.array([20, 0])}), ("count", {"drag_n": None})):
        np.savez(tmp_path / f"{name}.npz", **{k: v for k, v in {**arrays, **bad}.items() if v is not None})
        with pytest.raises(InputError, match="drag records are damaged"):
            load_map(tmp_path / f"{name}.npz")
    assert json.loads(arrays["meta"].tobytes())["format"] == "touchmap-map"


def test_an_object_of_an_unmeasured_material_answers_every_drag_with_its_one_level():
    """The simulated world gives a painted wall one friction level (drawn from its broad prior the first time
    it is touched) and each drag that level moved by its spot and noise; another wall draws its own."""
    from fusion.robot import SimulatedProbe

    class Walls(SimulatedProbe):
        def _touched(self, points):  # instance 1 and 2: painted walls; 3: plywood
            inst = np.array([int(np.reshape(points, (-1, 3))[0, 0])])
            kind = LIB.index("plywood") if inst[0] == 3 else LIB.index("painted_wall")
            return np.array([kind]), inst, np.zeros(1)

    class Scene:
        library = LIB

    world = Walls(Scene(), None)
    rng = np.random.default_rng(0)
    means = {i: [world(np.array([i, 0.0, 0.0]), rng).mean() for _ in range(30)] for i in (1, 2, 3)}
    assert sorted(world._levels) == [1, 2]
    for i in (1, 2):
        assert np.std(means[i]) < 0.06  # spot and noise, not the prior's 0.2
        assert abs(np.mean(means[i]) - world._levels[i]) < 0.03
    assert abs(world._levels[1] - world._levels[2]) > 1e-6


def test_drags_that_disagree_fall_back_to_their_contacts():
    m, seq, segment, candidates = fooled_board()
    ice = [r for r in heldout_samples("ice") if len(r) >= 20][0][:20]
    wood = [r for r in heldout_samples("wood") if len(r) >= 20][0][:20]
    first = m.probe_point(candidates[0] * 0.02, wood)
    apart = candidates[np.argmin(np.abs(np.linalg.norm(candidates - candidates[0], axis=1) - 5))]  # 10 cm
    second = m.probe_point(apart * 0.02, ice)
    assert second.segment == segment
    assert first.mode == "segment" and second.mode == "local: the segment's drags disagree"
    assert not m.segments.agrees(segment)
    assert board_share(m, seq, "wood") < 0.5  # neither drag speaks for the whole board now
    ice_id = LIB.index("ice")
    assert second.probs_after[ice_id] > 5 * second.probs_before[ice_id]  # but each still speaks for its contact


# -- the robot's choice of contacts ---------------------------------------------------------------------------

def test_a_segment_that_took_in_a_second_look_has_each_look_dragged():
    """The board's masks are the ground's (one mask over both), so the board is part of the ground's segment;
    vision sees it as rocks and the ground as grass. The robot's drags on that segment go to both looks, and the
    board is corrected; drags at random voxels of the segment alone would land on the far larger ground."""
    from fusion.robot import touch_segments
    from scenes.synthetic.groundtruth import friction_truth

    seq, frames = board()
    wood = next(o["id"] for o in seq.instances if o["name"] == "wooden board")
    ground = next(o["id"] for o in seq.instances if o["true_material"] == "grass")
    m = SemanticMap(LIB, voxel_size=0.02)
    wood_c, rocks_c = LIB.index("wood"), LIB.index("rocks")
    for f in frames:
        labels, inst = f.labels.copy(), f.instances.copy()
        labels[labels == wood_c] = rocks_c
        inst[inst == wood] = ground
        m.integrate(f.depth, f.color, labels, seq.intrinsics, f.pose, instances=inst)
    assert board_share(m, seq, "rocks") > 0.9

    def friction_at(point: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return friction_truth(LIB.materials[int(seq.scene.closest(point[None])[0][0])], rng, 20)[1]

    drags = touch_segments(m, friction_at, np.random.default_rng(0))
    hits = np.array([d["point"] for d in drags])
    _, on, _ = seq.scene.closest(hits)
    assert 0 < np.sum(on == wood) < len(hits)
    assert board_share(m, seq, "wood") >= 0.9


def test_a_segments_drags_go_round_its_looks_and_none_is_lost_on_a_look_off_the_surface():
    from fusion.robot import _surfaces

    look = np.array([0] * 10 + [1] * 6 + [2] * 5)
    near = np.ones(len(look), dtype=bool)
    assert [(len(g), m) for g, m in _surfaces(look, near, 5, 3)] == [(10, 1), (6, 1), (5, 1)]
    assert [(len(g), m) for g, m in _surfaces(look, near, 50, 3)] == [(21, 3)]  # no look that large: all as one
    near[10:16] = False  # look 1 has no voxel near the surface: its drag goes to the largest
    assert [(len(g), m) for g, m in _surfaces(look, near, 5, 3)] == [(10, 2), (5, 1)]


def test_contacts_are_drawn_inside_their_surface_away_from_its_neighbours():
    """Two surfaces side by side on a plane (x < 0 and x >= 0): at a reach of 2 voxels the voxels within 2 of
    the border are not inside; the robot's contacts come from the rest, in the order given, or from all when
    no voxel is inside."""
    from fusion.robot import first_inside, inside_surfaces
    from fusion.seams import VoxelIndex

    xs, ys = np.meshgrid(np.arange(-6, 6), np.arange(0, 5), indexing="ij")
    voxels = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size, dtype=np.int64)], axis=1)
    keys = np.where(voxels[:, 0] < 0, 1, 2)
    inside = inside_surfaces(VoxelIndex(None, voxels, np.arange(len(voxels)), compiled=False), keys, 2)
    np.testing.assert_array_equal(inside, np.abs(voxels[:, 0] + 0.5) > 2)
    order = np.random.default_rng(0).permutation(len(voxels))
    picked = first_inside(voxels[order], inside[order], 5)
    np.testing.assert_array_equal(picked, voxels[order][inside[order]][:5])
    border = np.abs(voxels[:, 0] + 0.5) < 1
    np.testing.assert_array_equal(first_inside(voxels[border], inside[border], 4), voxels[border][:4])


def test_the_robots_drags_do_not_depend_on_the_order_open3d_keeps_the_voxels_in(tmp_path, monkeypatch):
    """One map and one random generator give the same drags whatever order the map's voxels come in (Open3D's
    block buffer order differs between two runs that fuse the same frames)."""
    from fusion import robot
    from fusion.store import load_map, save_map
    from scenes.synthetic.groundtruth import friction_truth

    seq, frames = board()
    m = SemanticMap(LIB, voxel_size=0.02)
    for f in frames:
        m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose, instances=f.instances)
    save_map(m, tmp_path / "board.npz")

    def friction_at(point: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return friction_truth(LIB.materials[int(seq.scene.closest(point[None])[0][0])], rng, 20)[1]

    def contacts() -> np.ndarray:
        drags = robot.touch_segments(load_map(tmp_path / "board.npz"), friction_at, np.random.default_rng(3))
        return np.array([d["point"] for d in drags])

    first = contacts()
    monkeypatch.setattr(robot, "voxel_segments", lambda smap: tuple(a[::-1] for a in voxel_segments(smap)))
    assert len(first) >= 6
    np.testing.assert_allclose(contacts(), first)


def test_the_robot_places_its_contacts_inside_surfaces_of_a_map():
    """On the board map every contact the robot asks the probe for lies inside its surface: no surface voxel
    of another segment or look within the contact radius (checked by brute force over all surface voxels)."""
    from fusion import robot
    from fusion.segments import surface_key
    from inference.dirichlet import class_probabilities
    from scenes.synthetic.groundtruth import friction_truth

    seq, frames = board()
    m = SemanticMap(LIB, voxel_size=0.02)
    for f in frames:
        m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose, instances=f.instances)
    seg, flat, voxels = voxel_segments(m)
    s = m.settings
    surface = np.abs(m.read_attribute("tsdf", flat)[:, 0] * s.sdf_trunc) <= s.voxel_size
    keys = surface_key(seg, class_probabilities(m.read_beta(flat)[0].astype(np.float64)).argmax(axis=1))
    asked = []
    probe = m.probe_point
    m.probe_point = lambda point, friction: asked.append(np.asarray(point)) or probe(point, friction)
    robot.touch_segments(m, lambda p, rng: friction_truth(LIB.materials[int(seq.scene.closest(p[None])[0][0])],
                                                          rng, 20)[1], np.random.default_rng(0))
    assert len(asked) >= 6
    reach = np.ceil(s.contact_radius / s.voxel_size)
    at = {tuple(v): k for v, k in zip(voxels.tolist(), keys.tolist())}
    for point in asked:
        v = np.rint(point / s.voxel_size).astype(np.int64)
        near = np.linalg.norm(voxels[surface] - v, axis=1) <= reach
        assert set(keys[surface][near].tolist()) == {at[tuple(v.tolist())]}


def test_the_simulated_probe_answers_with_the_surface_its_approach_meets_not_the_one_it_covers():
    """The ice scene's 6 mm patch lies on the floor: at the map's voxel centres over the patch the covered
    floor's top is as near as the patch, and a probe coming down along the map's normal meets the patch;
    the samples are held-out ice, a consecutive piece of one of its runs."""
    from fusion.pipeline import map_sequence
    from fusion.robot import DRAG_SAMPLES, SimulatedProbe
    from scenes import make_scene

    seq = make_scene("ice", frames=6, width=160, height=120, noise=False)
    run = map_sequence(seq, segmenter="labels", voxel_size=0.01)
    patch = next(o["id"] for o in seq.instances if o["name"] == "ice patch")
    _, _, voxels = voxel_segments(run.map)
    centres = voxels * 0.01
    below = seq.scene.raycast(centres + [0.0, 0.0, 0.05], np.array([0.0, 0.0, -1.0])).instance == patch
    _, nearest, _ = seq.scene.closest(centres)
    over = centres[below & (nearest != patch)]  # under the patch's top, nearest to the floor it covers
    assert len(over) >= 10
    world = SimulatedProbe(seq.scene, run.map)
    assert np.mean(world.instance(over) == patch) > 0.9
    samples = world(over[0], np.random.default_rng(0))
    assert len(samples) == DRAG_SAMPLES
    assert any(np.array_equal(samples, r[i:i + DRAG_SAMPLES]) for r in heldout_samples("ice")
               for i in range(len(r) - DRAG_SAMPLES + 1))
