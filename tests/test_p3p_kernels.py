"""The leg-length solver of Church's method (estimate/_p3p_kernels.py) against independent references.

* Its quartic root finder (Aberth–Ehrlich with an inclusion cover) against numpy.roots (companion-matrix
  eigenvalues) and the roots each quartic was built from, on random quartics with simple, multiple,
  clustered and complex-pair roots and coefficients over hundreds of orders of magnitude: every root
  of the polynomial lies within the returned cover of one approximation.
* The solver against a vectorised numpy reference of the former method (companion eigenvalues of the
  same quartic, every u of eqs. (A) and (B), Newton's eq. (22) for a fixed number of steps, the same
  acceptance and de-duplication): the same solution sets on both 10 000-triangle protocols of
  tests/test_noise_free.py (which also checks the truth and OpenCV's P3P/AP3P solutions against them).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from test_noise_free import _rays, random_triangles

from checkerpose.estimate import _p3p_kernels
from checkerpose.estimate.church import _cosine_law_terms, leg_lengths_batch

EPS = np.finfo(np.float64).eps


def _roots(coefficients):
    """The kernel's roots and covers of a polynomial given lowest degree first."""
    roots = np.empty(4, dtype=np.complex128)
    cover = np.empty(4)
    degree, _ = _p3p_kernels._polynomial_roots(np.asarray(coefficients, dtype=np.float64), roots, cover)
    return roots[:degree], cover[:degree]


def _from_roots(roots, leading=1.0):
    """Real coefficients, lowest degree first, of leading · ∏(z − root)."""
    return np.real(np.polynomial.polynomial.polyfromroots(roots)) * leading


def _assert_covered(reference, roots, cover, slack):
    """Each reference root within ``cover`` of a distinct approximation (the best pairing), plus ``slack``
    (the reference's own error, absolute)."""
    best = min(
        max(abs(reference[i] - roots[k]) - cover[k] - slack[i] for i, k in enumerate(pairing))
        for pairing in itertools.permutations(range(len(roots)))
    )
    assert best <= 0.0, (reference, roots, cover)


def _random_roots(rng, kind):
    """Four roots of one kind and the error to allow a backward-stable reference on each, relative to its
    modulus (~ε^(1/m) for an m-fold cluster)."""
    scale = 10.0 ** rng.uniform(-3, 3)
    if kind == "simple":
        return rng.uniform(-1, 1, 4) * scale, 1e-10
    if kind == "pairs":
        a, b = (
            (rng.uniform(-1, 1) + 1j * rng.uniform(0.01, 1)) * scale,
            (rng.uniform(-1, 1) + 1j * rng.uniform(0.01, 1)),
        )
        return np.array([a, np.conj(a), b * scale, np.conj(b) * scale]), 1e-10
    if kind == "real and pair":
        a = (rng.uniform(-1, 1) + 1j * rng.uniform(0.01, 1)) * scale
        return np.array([a, np.conj(a), *rng.uniform(-1, 1, 2) * scale]), 1e-10
    if kind == "double":
        r = rng.uniform(-1, 1, 3) * scale
        return np.array([r[0], r[0], r[1], r[2]]), 1e-6
    if kind == "two doubles":
        r = rng.uniform(-1, 1, 2) * scale
        return np.array([r[0], r[0], r[1], r[1]]), 1e-6
    if kind == "triple":
        r = rng.uniform(-1, 1, 2) * scale
        return np.array([r[0], r[0], r[0], r[1]]), 1e-4
    if kind == "quadruple":
        r = rng.uniform(0.1, 1) * rng.choice([-1, 1]) * scale
        return np.full(4, r), 1e-2
    if kind == "cluster":  # three roots within 1e-6 relative of each other
        r = rng.uniform(0.1, 1) * scale
        return np.array([r, r * (1 + 1e-6), r * (1 - 1e-6), -r]), 1e-4
    if kind == "spread":  # moduli over 8 orders of magnitude (a wider spread drops the leading term, as documented)
        return rng.choice([-1, 1], 4) * 10.0 ** rng.uniform(-5, 3, 4), 1e-9
    raise AssertionError(kind)


KINDS = ["simple", "pairs", "real and pair", "double", "two doubles", "triple", "quadruple", "cluster", "spread"]


@pytest.mark.parametrize("kind", KINDS)
def test_every_root_is_within_its_cover_against_numpy_roots_and_the_construction(kind):
    rng = np.random.default_rng(KINDS.index(kind) + 101)
    for _ in range(300):
        true_roots, relative = _random_roots(rng, kind)
        leading = 10.0 ** rng.uniform(-100, 100)  # coefficients anywhere in 1e-100 … 1e100
        coefficients = _from_roots(true_roots, leading)
        roots, cover = _roots(coefficients)
        assert len(roots) == 4 and np.all(np.isfinite(roots)) and np.all(cover >= 0)
        # numpy.roots wants the highest degree first; its error on an m-fold root is ~ε^(1/m) as ours
        reference = np.roots(coefficients[::-1])
        size = np.max(np.abs(true_roots))
        slack = relative * np.maximum(np.abs(reference), 1e-12 * size)
        _assert_covered(reference, roots, cover, slack)
        _assert_covered(true_roots, roots, cover, relative * np.abs(true_roots) + 1e-12 * size)


@pytest.mark.parametrize("kind", ["simple", "pairs", "real and pair", "spread"])
def test_the_cover_of_simple_roots_is_tight(kind):
    """The cover is informative: simple roots at least a tenth of the largest modulus apart are pinned to
    1e-9 of it (moduli over 8 orders: each to 1e-9 of its own)."""
    rng = np.random.default_rng(KINDS.index(kind) + 202)
    tested = 0
    for _ in range(300):
        true_roots, _ = _random_roots(rng, kind)
        largest = np.max(np.abs(true_roots))
        gap = min(abs(a - b) for a, b in itertools.combinations(true_roots, 2))
        if gap < 0.1 * largest and kind != "spread":
            continue
        roots, cover = _roots(_from_roots(true_roots))
        scale = np.abs(roots) if kind == "spread" else largest
        assert np.all(cover <= 1e-9 * scale), (true_roots, roots, cover)
        tested += 1
    assert tested >= 30


def test_degenerate_polynomials():
    roots, cover = _roots([0.0, 0.0, 2.0, -3.0, 1.0])  # z²(z − 1)(z − 2): exact zeros deflated
    assert sorted(roots.real) == pytest.approx([0.0, 0.0, 1.0, 2.0], abs=1e-14)
    assert np.all(roots.imag == pytest.approx(0.0, abs=1e-14))
    assert np.all(cover[:2] == 0.0) and np.all(cover <= 1e-12)
    roots, _ = _roots([-6.0, 11.0, -6.0, 1.0, 1e-20])  # a negligible leading coefficient: degree 3
    assert sorted(roots.real) == pytest.approx([1.0, 2.0, 3.0], rel=1e-13)
    roots, _ = _roots([0.0, 0.0, 0.0, 0.0, 0.0])
    assert len(roots) == 0


def test_a_division_by_zero_in_the_root_finder_gives_nan_not_an_exception():
    # 1/0 in the Aberth step (two approximations bitwise equal, or p′(z_k) = 0): NaN, stopped by its guards
    assert not np.isfinite(_p3p_kernels._reciprocal(0j))
    # z⁴ − z³ − z²/2 + 1 from its unit start circle unturned: the first start is z = 1, where p′ = 0 exactly
    monic = np.array([1.0, 0.0, -0.5, -1.0, 1.0])
    z = np.empty(4, dtype=np.complex128)
    cover = np.empty(4)
    worst = _p3p_kernels._aberth(monic, 4, 0.0, z, cover)
    assert z[0] == 1.0 and worst > _p3p_kernels._TIGHT_COVER  # that approximation stopped; the cover says so
    _assert_covered(np.roots(monic[::-1]), z, cover, np.full(4, 1e-12))  # and still bounds every root
    roots, cover = _roots(monic)  # the root finder restarts from turned circles: a tight cover
    assert np.all(cover <= 1e-12)
    _assert_covered(np.roots(monic[::-1]), roots, cover, np.full(4, 1e-12))


@pytest.mark.parametrize(
    "terms",
    [
        (0.0, 0.0, 0.0, 1.0, 1.0, 1.0),  # one ray, three points: |r_i − r_j| = 1 for all three pairs has no solution
        (0.1, 0.1, 0.1, 0.0, 0.0, 0.0),  # one point, three rays: only r = 0
        (0.1, 0.2, 0.1, 1.0, 1.0, 0.0),  # points 3 and 1 one, their rays apart: r1 = r3 = 0
    ],
)
def test_degenerate_terms_give_no_solution_and_raise_nothing(terms):
    # a zero side d31 divides by zero in the quartic's ratios; numpy's error model gives inf/NaN there
    out = np.empty((_p3p_kernels.P3P_CANDIDATES, 3))
    assert _p3p_kernels.p3p_leg_lengths_kernel(*terms, out) == 0
    assert _p3p_kernels.p3p_leg_lengths_kernel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, out) >= 0  # a continuum: a clean count


@pytest.mark.parametrize("kind", KINDS)
def test_the_real_axis_fallback_finds_every_real_root_against_numpy_roots(kind):
    rng = np.random.default_rng(KINDS.index(kind) + 303)
    out = np.empty(7)
    for _ in range(300):
        true_roots, relative = _random_roots(rng, kind)
        coefficients = _from_roots(true_roots, 10.0 ** rng.uniform(-20, 20))
        found = out[: _p3p_kernels._real_axis_candidates(coefficients, 4, out)]
        reference = np.roots(coefficients[::-1])
        size = np.max(np.abs(true_roots))
        for root in reference[np.abs(reference.imag) <= relative * np.abs(reference)].real:
            assert np.min(np.abs(found - root)) <= 2 * relative * max(abs(root), 1e-12 * size), (root, found)


# --- the leg lengths against a vectorised reference of the companion-matrix method ------------------------


def _conv(a, b):
    """Products of polynomials (lowest degree first) row by row: (B, n) × (B, m) → (B, n + m − 1)."""
    out = np.zeros((a.shape[0], a.shape[1] + b.shape[1] - 1))
    for i in range(a.shape[1]):
        for j in range(b.shape[1]):
            out[:, i + j] += a[:, i] * b[:, j]
    return out


def _residuals(r, s, d):
    """Eq. (21), (r_i − r_j)² + 2 r_i r_j s_ij − d_ij², for candidates r (B, C, 3)."""
    i, j = [0, 1, 2], [1, 2, 0]
    return (r[..., i] - r[..., j]) ** 2 + 2 * r[..., i] * r[..., j] * s[:, None] - d[:, None]


def _newton_step(r, s, d):
    """D⁻¹ e of eq. (22) for candidates r (B, C, 3), D the sparse Jacobian of eqs. (21) (0 where D is singular or
    not finite)."""
    e = _residuals(r, s, d)
    ss = s[:, None, :]
    D = np.zeros(r.shape + (3,))
    for row, (i, j) in enumerate([(0, 1), (1, 2), (2, 0)]):
        D[..., row, i] = 2 * (r[..., i] - r[..., j]) + 2 * r[..., j] * ss[..., row]
        D[..., row, j] = 2 * (r[..., j] - r[..., i]) + 2 * r[..., i] * ss[..., row]
    ok = np.isfinite(D).all(axis=(2, 3)) & (np.abs(np.linalg.det(np.where(np.isfinite(D), D, 1))) > 0)
    step = np.linalg.solve(np.where(ok[..., None, None], D, np.eye(3)), np.where(ok[..., None], e, 0)[..., None])
    return step[..., 0]


def _reference_leg_lengths(s, d):
    """Every positive solution of eqs. (21) by the companion matrix's eigenvalues and Newton: (B, 20, 3)
    solutions (NaN rows beyond each trial's count) and the counts."""
    s12, s23, s31 = s.T
    d12, d23, d31 = d.T
    rho_12, rho_23, rho = d12 / d31, d23 / d31, (d23 - d12) / d31
    K = np.column_stack([2 * s31, 2 * s31, np.ones_like(s31)])
    Nu = np.column_stack([-rho * K[:, 0], 2 - rho * K[:, 1], 1 - rho * K[:, 2]])
    Du = np.column_stack([2 * (s12 - s23), 2 * (1 - s23)])
    NmD = Nu - np.column_stack([Du, np.zeros_like(s12)])
    quartic = _conv(NmD, NmD) + 2 * s12[:, None] * np.pad(_conv(Nu, Du), ((0, 0), (0, 1)))
    quartic -= rho_12[:, None] * _conv(_conv(Du, Du), K)
    companion = np.zeros((len(s), 4, 4))
    companion[:, 0, :] = -quartic[:, 3::-1] / quartic[:, 4:5]
    companion[:, [1, 2, 3], [0, 1, 2]] = 1.0
    w = np.linalg.eigvals(companion).real  # (B, 4): every root's real part
    v = 1 + w
    k_w = w * w + 2 * s31[:, None] * (w + 1)
    r1 = np.sqrt(d31[:, None] / np.where(k_w > 0, k_w, np.nan))
    du = Du[:, :1] + Du[:, 1:] * w
    nu = Nu[:, :1] + w * (Nu[:, 1:2] + w * Nu[:, 2:])
    root_b = np.sqrt(np.maximum(rho_12[:, None] * k_w - s12[:, None] * (2 - s12[:, None]), 0))
    root_a = np.sqrt(np.maximum(rho_23[:, None] * k_w - v * v * (s23 * (2 - s23))[:, None], 0))
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.stack(
            [
                (nu - du) / du,
                -s12[:, None] + root_b,
                -s12[:, None] - root_b,
                w - v * s23[:, None] + root_a,
                w - v * s23[:, None] - root_a,
            ],
            axis=2,
        ).reshape(len(s), 20)
    r = np.stack([np.repeat(r1, 5, axis=1), (1 + x) * np.repeat(r1, 5, axis=1), np.repeat(v * r1, 5, axis=1)], 2)
    # eq. (22) for 40 steps; a candidate that one step leaves bit for bit where it was is at a fixed point of the
    # iteration (the next step is the same computation on the same numbers), so it leaves the batch: the result is
    # the 40th iterate of every candidate, as iterating all of them would give
    trial = np.repeat(np.arange(len(s)), r.shape[1])  # the trial of each candidate of r.reshape(-1, 3)
    legs = r.reshape(-1, 3).copy()
    moving = np.arange(len(legs))
    with np.errstate(all="ignore"):
        for _ in range(40):
            before = legs[moving][:, None, :]  # (A, 1, 3): one trial's candidate per row
            after = before - _newton_step(before, s[trial[moving]], d[trial[moving]])
            still = (after == before) | (np.isnan(after) & np.isnan(before))
            legs[moving] = after[:, 0]
            moving = moving[~still.all(axis=(1, 2))]
        r = legs.reshape(r.shape)
        residual = np.max(np.abs(_residuals(r, s, d)), axis=2) / np.max(d, axis=1)[:, None]
    good = (residual <= 1e-10) & np.all(r > 0, axis=2)
    # each trial's good candidates, smallest residual first, kept unless within the tolerance of one kept before;
    # the trials side by side (one candidate rank at a time): slots not yet filled are NaN, never within it
    solutions = np.full((len(s), 20, 3), np.nan)
    counts = np.zeros(len(s), dtype=int)
    tolerance = 1e-7 * np.sqrt(np.max(d, axis=1))
    trials = np.arange(len(s))
    order = np.argsort(np.where(good, residual, np.inf), axis=1)  # the good ones first: the others are inf
    for rank in range(order.shape[1]):
        candidate = order[:, rank]
        legs = r[trials, candidate]  # (B, 3)
        known = np.any(np.max(np.abs(solutions - legs[:, None, :]), axis=2) <= tolerance[:, None], axis=1)
        new = good[trials, candidate] & ~known
        solutions[trials[new], counts[new]] = legs[new]
        counts[new] += 1
    return solutions, counts


@pytest.mark.parametrize(
    "half_size, depth",
    [(1.0, (3.0, 10.0)), (75.0, (1600.0, 6400.0))],  # tests/test_noise_free.py's protocols
)
def test_the_same_solutions_as_the_companion_matrix_method_on_10000_triangles(half_size, depth):
    rng = np.random.default_rng(2026)
    obj, _, image_points, K = random_triangles(rng, 10_000, half_size, depth)
    rays = _rays(image_points, K)
    s, d = _cosine_law_terms(rays, obj)
    reference, reference_counts = _reference_leg_lengths(s, d)
    solutions, counts = leg_lengths_batch(rays, obj)
    assert np.array_equal(counts, reference_counts), np.flatnonzero(counts != reference_counts)[:10]
    # each reference solution is one of ours, to 1e-9 of its longest leg: (trial, reference, ours) distances,
    # ours beyond a trial's count never the nearest, the references beyond it not checked
    slots = np.arange(solutions.shape[1])
    ours = np.where((slots < counts[:, None])[..., None], solutions, np.inf)
    theirs = reference[:, : solutions.shape[1]]
    distance = np.max(np.abs(ours[:, None, :, :] - theirs[:, :, None, :]), axis=3)
    found = np.min(distance, axis=2) <= 1e-9 * np.max(theirs, axis=2)
    missed = (slots < counts[:, None]) & ~found
    b = np.flatnonzero(missed.any(axis=1))[:1]
    assert not missed.any(), (b, solutions[b, : counts[b[0]]], reference[b, : counts[b[0]]])


def test_a_loose_cover_still_finds_every_solution(monkeypatch):
    """Where the roots' cover is not tight, the real-axis fallback alone finds every solution: the quartic's
    approximations replaced by NaN with a loose cover (the kernel run as Python, its callees compiled)."""
    real_roots = _p3p_kernels._polynomial_roots

    def no_roots(coefficients, roots, cover):
        degree, _ = real_roots(coefficients, roots, cover)
        roots[:] = np.nan
        cover[:] = np.inf
        return degree, False

    monkeypatch.setattr(_p3p_kernels, "_polynomial_roots", no_roots)
    kernel = _p3p_kernels.p3p_leg_lengths_kernel.py_func
    for seed, (half_size, depth) in enumerate([(1.0, (3.0, 10.0)), (75.0, (1600.0, 6400.0))]):
        obj, _, image_points, K = random_triangles(np.random.default_rng(seed + 7), 1000, half_size, depth)
        s, d = _cosine_law_terms(_rays(image_points, K), obj)
        reference, reference_counts = _reference_leg_lengths(s, d)
        out = np.empty((_p3p_kernels.P3P_CANDIDATES, 3))
        for b in range(len(obj)):
            count = kernel(*s[b], *d[b], out)
            assert count == reference_counts[b], (b, out[:count], reference[b, : reference_counts[b]])
            for leg in reference[b, :count]:
                assert np.min(np.max(np.abs(out[:count] - leg), axis=1)) <= 1e-9 * np.max(leg), b
