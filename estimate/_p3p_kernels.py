"""Church's leg lengths (Appendix B, eqs. 21–22): every positive solution of the cosine-law equations.

The quartic the three equations reduce to (Grunert 1841, in w = v − 1) has its four roots found by
the Aberth–Ehrlich iteration (:func:`_polynomial_roots`), with no companion matrix and no LAPACK:

* **Scale**: z = σ y with σ a power of two near the roots' geometric mean modulus |a_0/a_n|^(1/n)
  (exact in floating point), so every modulus and squared modulus of the iteration is in range and a
  complex reciprocal can be conj(z)/|z|² (one real division) instead of a guarded division.
* **Start** (Bini 1996): the initial approximations lie on circles whose radii are read off the
  Newton polygon of the coefficients (the upper convex hull of (j, log|a_j|)): one circle per hull
  edge, as many points on it as the edge is long, turned off the real axis. So coefficients spanning
  many orders of magnitude start every approximation at its root's scale. Zero trailing coefficients
  are exact roots at 0 and are deflated.
* **Stop**: an approximation stops moving when |p(z)| is below Horner's rounding bound
  8 n ε Σ|a_j||z|^j — z is then an exact root of a polynomial whose coefficients differ from p's by
  that rounding (backward stable, like the companion matrix's eigenvalues).
* **Coverage** (proof that no root is missed): with the Weierstrass corrections
  W_k = p(z_k) / ∏_{j≠k}(z_k − z_j) (p monic), every root of p lies in the union of the discs
  |z − z_k| ≤ n |W_k|, and each connected component of m discs holds exactly m roots with multiplicity
  (Carstensen 1991, the Gerschgorin theorem of the Weierstrass matrix). :func:`_polynomial_roots`
  returns, for each z_k, the diameter bound of its component (Σ 2 n|W_k| over it, |p(z_k)| enlarged
  by the rounding bound): every root of that component is within it of z_k. Two approximations on
  one simple root — the only way a root can be missed — make the bound of their component large; the
  iteration then restarts from turned circles (at most ``_RESTARTS`` times) and keeps the best cover.
  Where even that is not tight (``_TIGHT_COVER``), the real axis is searched a second way
  (:func:`_real_axis_candidates`: bisection between the real roots of the derivatives, bottom up),
  and its real roots of p and p′ are candidates besides the four approximations' real parts: each
  candidate is residual-checked, so extra ones cannot add a wrong solution, and no real root is
  missed whatever the cover.
* **Errors**: the root finder's kernels use numpy's error model, so a division by zero (two
  approximations bitwise equal, p′(z_k) = 0) gives inf or NaN, which the finiteness guards stop,
  instead of raising.
  Near-multiple roots come out as close approximations (possibly a complex pair) with a cover of
  the cluster's size (~ε^(1/m) for an m-fold root, as for any backward-stable method): the real part
  of each of the four approximations is a candidate, whatever its imaginary part.

Every candidate v = 1 + Re z_k gets every u the equations allow (five), and each is polished by the
paper's Newton step (eq. 22) on the full system, kept when it converges to a positive point whose
residuals vanish to rounding. Newton stops at a step of rounding size (4ε relative), or at a step
below 1e-8 relative that does not shrink (its steps shrink, quadratically, or by half at a
near-double root, until rounding takes over): beyond that it only moves within rounding.
Polishing is skipped only for a start that is bit for bit one already polished (the same start
polishes to the same point) or lies within ``_P3P_SAME_START`` (1e-10 of the longest side) of a
solution already kept: Newton from there converges to that solution (its basin reaches about half way
to the nearest other solution), or to one within the distinct tolerance (1e-7) that the
de-duplication would merge with it.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["P3P_CANDIDATES", "p3p_leg_lengths_batch_kernel", "p3p_leg_lengths_kernel"]

# --- every positive solution of the cosine-law equations (21) ---------------------------------------------
#
# Cancellation-free form. With s_ij = 1 − cos θ_ij = ‖b̂_i − b̂_j‖²/2 (from the chord, exact to rounding
# even for nearly parallel rays), eq. (21) reads (r_i − r_j)² + 2 r_i r_j s_ij = d_ij². Written with
# cos θ_ij, a far target (rays ~0.1 rad apart, legs ~10× the sides) loses (r/d)² ≈ 100× to cancellation
# in every residual and in the quartic's coefficients, and three solutions within ~1 % of each other
# then come out of the quartic ~1e-5 off — enough for Newton to fall into a neighbour and lose one.

P3P_CANDIDATES = 20  # rows of the solutions out: 4 roots of the quartic × 5 values of u (more than are distinct)
_P3P_NEWTON_STEPS = 40  # quadratic convergence needs ~5; at a near-double root it is linear
_P3P_RESIDUAL_TOLERANCE = 1e-10  # largest residual of (21) relative to the largest squared side
_P3P_DISTINCT_TOLERANCE = 1e-7  # solutions closer than this, relative to the longest side, are one
_ROUNDING_STEP = 4.0 * 2.220446049250313e-16  # a Newton step this small relative to r is rounding
_SMALL_STEP = 1e-8  # a step below this (relative) that does not shrink is rounding too
_P3P_SAME_START = 1e-10  # a start this close (relative to the longest side) to a kept solution is that solution

_ABERTH_ITERATIONS = 120  # quadratic (cubic near convergence) from the Newton-polygon start: ~5–10 typical
_RESTARTS = 2  # further starts, turned, when the cover of the first is not tight
_TIGHT_COVER = 1e-6  # a cover below this fraction of 1 + |y| (y = z/σ, the scaled root) needs no restart
_EPS = 2.220446049250313e-16
_BISECTIONS = 200  # halvings of [−R, R] in the fallback: R 2^−200 is far below the roots' rounding
_MAX_W = 4 + 7  # candidate roots w: the quartic's four, and the fallback's real roots of p and p′
_MAX_STARTS = 5 * _MAX_W  # each with five values of u
_HORNER_ROUNDING = 8.0 * _EPS  # per degree: |fl(p(z)) − p(z)| ≤ 8 n ε Σ|a_j||z|^j (complex Horner, Higham 2002 §5.1)


@njit(cache=True, error_model="numpy")
def _horner(monic, degree, z):
    """p(z), p'(z) and Σ|a_j||z|^j of the monic polynomial ``monic`` (lowest degree first)."""
    p = monic[degree] + 0.0j
    dp = 0.0j
    size = abs(monic[degree])
    modulus = np.sqrt(z.real * z.real + z.imag * z.imag)
    for j in range(degree - 1, -1, -1):
        dp = dp * z + p
        p = p * z + monic[j]
        size = size * modulus + abs(monic[j])
    return p, dp, size


@njit(cache=True, error_model="numpy")
def _reciprocal(z):
    """1/z as conj(z)/|z|² (one real division; the scaled roots of :func:`_aberth` keep |z|² in range)."""
    inverse = 1.0 / (z.real * z.real + z.imag * z.imag)
    return complex(z.real * inverse, -z.imag * inverse)


@njit(cache=True)
def _newton_polygon_start(monic, degree, turn, z):
    """Initial approximations (Bini 1996): on one circle per edge of the upper convex hull of
    (j, log|a_j|), radius (|a_i|/|a_k|)^(1/(k−i)) for the edge (i, k), k − i points on it, turned by
    ``turn`` rad and by the edge's offset so that none lies on the real axis. ``monic[0] ≠ 0``."""
    hull = np.empty(degree + 1, dtype=np.int64)  # indices of the hull's vertices, increasing
    logs = np.empty(degree + 1)
    size = 0
    for j in range(degree + 1):
        if monic[j] == 0.0:
            continue
        logs[j] = np.log(abs(monic[j]))
        while size >= 2:  # drop the last vertex while it lies on or below the chord to j
            i0, i1 = hull[size - 2], hull[size - 1]
            if (logs[i1] - logs[i0]) * (j - i0) <= (logs[j] - logs[i0]) * (i1 - i0):
                size -= 1
            else:
                break
        hull[size] = j
        size += 1
    slot = 0
    for e in range(size - 1):
        i, k = hull[e], hull[e + 1]
        m = k - i
        radius = np.exp((logs[i] - logs[k]) / m)
        for q in range(m):
            angle = 2.0 * np.pi * q / m + 2.0 * np.pi * e / degree + turn
            z[slot] = complex(radius * np.cos(angle), radius * np.sin(angle))
            slot += 1


@njit(cache=True, error_model="numpy")
def _aberth(monic, degree, turn, z, cover):
    """Aberth–Ehrlich iteration from :func:`_newton_polygon_start`; ``cover[k]`` receives the diameter
    bound of the inclusion component of ``z[k]`` (module docstring). Returns the largest cover relative
    to 1 + |z_k|. ``monic`` is scaled so that its roots' geometric mean modulus is ~1."""
    _newton_polygon_start(monic, degree, turn, z)
    done = 0  # bit k: z[k] has stopped
    for _ in range(_ABERTH_ITERATIONS):
        moving = False
        for k in range(degree):  # Gauss–Seidel: each update uses the latest of the others
            if done & (1 << k):
                continue
            p, dp, size = _horner(monic, degree, z[k])
            noise = _HORNER_ROUNDING * degree * size
            if p.real * p.real + p.imag * p.imag <= noise * noise:
                done |= 1 << k  # a root of a polynomial within rounding of p: backward stable
                continue
            repulsion = 0.0j
            for j in range(degree):
                if j != k:
                    repulsion += _reciprocal(z[k] - z[j])
            ratio = p * _reciprocal(dp)
            step = ratio * _reciprocal(1.0 - ratio * repulsion)
            if not (np.isfinite(step.real) and np.isfinite(step.imag)):
                done |= 1 << k
                continue
            z[k] -= step
            step_sq = step.real * step.real + step.imag * step.imag
            if step_sq <= (_EPS * _EPS) * (z[k].real * z[k].real + z[k].imag * z[k].imag):
                done |= 1 << k
            else:
                moving = True
        if not moving:
            break
    # Carstensen's inclusion discs |z − z_k| ≤ n |W_k| and their connected components
    radius = np.empty(degree)
    for k in range(degree):
        p, _, size = _horner(monic, degree, z[k])
        gaps = 1.0
        for j in range(degree):
            if j != k:
                gaps *= abs(z[k] - z[j])
        bound = abs(p) + _HORNER_ROUNDING * degree * size
        radius[k] = degree * bound / gaps if gaps > 0.0 else np.inf
    component = np.arange(degree)
    for k in range(degree):  # union of overlapping discs (n ≤ 4: relabel until stable)
        for j in range(degree):
            if abs(z[k] - z[j]) <= radius[k] + radius[j] and component[j] != component[k]:
                old, new = max(component[j], component[k]), min(component[j], component[k])
                for q in range(degree):
                    if component[q] == old:
                        component[q] = new
    worst = 0.0
    for k in range(degree):
        diameter = 0.0
        for j in range(degree):
            if component[j] == component[k]:
                diameter += 2.0 * radius[j]
        cover[k] = diameter
        relative = diameter / (1.0 + abs(z[k]))
        worst = max(worst, relative) if np.isfinite(relative) else np.inf
    return worst


@njit(cache=True, error_model="numpy")
def _polynomial_roots(coefficients, roots, cover):
    """All complex roots of a real polynomial (lowest degree first, length ≤ 5), with a cover of each.

    Leading coefficients below 1e-13 of the largest are dropped (those roots lie beyond ~1e13);
    the roots fill ``roots`` first, the rest is NaN. ``cover[k]`` (same length) bounds the distance
    from ``roots[k]`` to every root of p in its inclusion component (0 for an exact root at 0, inf
    where no bound holds): every root of p is within its cover of one of ``roots``. Returns the degree
    and whether the cover is tight (every cover below ``_TIGHT_COVER`` of 1 + |y|, y the scaled root):
    where it is not, :func:`_real_axis_candidates` finds the real roots another way.
    """
    scale = 0.0
    for c in coefficients:
        scale = max(scale, abs(c))
    for i in range(roots.shape[0]):
        roots[i] = np.nan
        cover[i] = np.nan
    if scale == 0.0:
        return 0, True
    degree = coefficients.shape[0] - 1
    while degree > 0 and abs(coefficients[degree]) <= 1e-13 * scale:
        degree -= 1
    if degree == 0:
        return 0, True
    zeros = 0  # trailing zero coefficients: exact roots at 0
    while coefficients[zeros] == 0.0:
        roots[zeros] = 0.0
        cover[zeros] = 0.0
        zeros += 1
    rest = degree - zeros
    if rest == 0:
        return degree, True
    # z = σ y, σ a power of two near the roots' geometric mean modulus |a_0/a_n|^(1/n): exact scaling
    sigma = 2.0 ** np.round(np.log2(abs(coefficients[zeros] / coefficients[degree])) / rest)
    monic = np.empty(rest + 1)
    inverse = 1.0 / sigma
    for j in range(rest + 1):  # b_j = a_j σ^(j−n) / a_n, one exact factor at a time (σ^(j−n) may not be a float)
        monic[j] = coefficients[zeros + j] / coefficients[degree]
        for _ in range(rest - j):
            monic[j] *= inverse
    z = np.empty(rest, dtype=np.complex128)
    z_cover = np.empty(rest)
    best = np.inf
    for attempt in range(1 + _RESTARTS):
        worst = _aberth(monic, rest, 0.7 + 1.3 * attempt, z, z_cover)
        if worst < best:
            best = worst
            for k in range(rest):
                roots[zeros + k] = sigma * z[k]
                cover[zeros + k] = sigma * z_cover[k]
        if best <= _TIGHT_COVER:
            break
    return degree, best <= _TIGHT_COVER


@njit(cache=True, error_model="numpy")
def _evaluate(coefficients, degree, x):
    """p(x) by Horner's rule, ``coefficients`` lowest degree first."""
    value = coefficients[degree]
    for j in range(degree - 1, -1, -1):
        value = value * x + coefficients[j]
    return value


@njit(cache=True, error_model="numpy")
def _bisect(coefficients, degree, lo, hi, value_lo):
    """The root of p in [lo, hi], where p changes sign once (``value_lo`` = p(lo)), to the last bit."""
    for _ in range(_BISECTIONS):
        middle = 0.5 * (lo + hi)
        if middle <= lo or middle >= hi:
            break
        value = _evaluate(coefficients, degree, middle)
        if value == 0.0:
            return middle
        if (value < 0.0) == (value_lo < 0.0):
            lo, value_lo = middle, value
        else:
            hi = middle
    return 0.5 * (lo + hi)


@njit(cache=True, error_model="numpy")
def _real_axis_candidates(coefficients, degree, out):
    """Every real root of p and of p′ (``coefficients`` lowest degree first, degree ≤ 4), without the
    complex roots: the fallback of a cover that is not tight. Returns their count, in ``out`` (≥ 2n − 1).

    Bottom up from p^(n−1) (linear): between consecutive real roots of p^(k+1) (and the Cauchy bound
    ±R, R = 1 + max|a_j/a_n|, which bounds the roots of every derivative by Gauss–Lucas) p^(k) is
    monotone, so it has a root there exactly where it changes sign, found by bisection. The real roots
    of p′ are kept too: a double real root of p, or a near-double one that came out as a complex pair,
    is one of them to rounding.
    """
    if degree < 1:
        return 0
    bound = 0.0
    for j in range(degree):
        bound = max(bound, abs(coefficients[j] / coefficients[degree]))
    bound += 1.0
    derivative = np.empty(degree + 1)  # the k-th derivative of p, lowest degree first
    points = np.empty(degree + 1)  # the real roots of the level above, sorted, between −R and R
    roots = np.empty(degree + 1)
    n_points = 0
    count = 0
    for k in range(degree - 1, -1, -1):
        order = degree - k
        for j in range(order + 1):  # a_{j+k} (j+k)!/j!
            factor = 1.0
            for q in range(j + 1, j + k + 1):
                factor *= q
            derivative[j] = coefficients[j + k] * factor
        n_roots = 0
        lo = -bound
        value_lo = _evaluate(derivative, order, lo)
        for i in range(n_points + 1):
            hi = points[i] if i < n_points else bound
            value_hi = _evaluate(derivative, order, hi)
            if value_lo == 0.0:
                if n_roots == 0 or roots[n_roots - 1] != lo:
                    roots[n_roots] = lo
                    n_roots += 1
            elif value_hi != 0.0 and (value_lo < 0.0) != (value_hi < 0.0):
                roots[n_roots] = _bisect(derivative, order, lo, hi, value_lo)
                n_roots += 1
            lo, value_lo = hi, value_hi
        if k <= 1:  # the real roots of p′ (k = 1), then of p (k = 0), are candidates
            for i in range(n_roots):
                out[count] = roots[i]
                count += 1
        for i in range(n_roots):
            points[i] = roots[i]
        n_points = n_roots
    return count


@njit(cache=True)
def _cosine_law_residuals(r1, r2, r3, s12, s23, s31, d12, d23, d31):
    """e_ij = (r_i − r_j)² + 2 r_i r_j s_ij − d_ij² (eq. 21), pairs (1,2), (2,3), (3,1)."""
    return (
        (r1 - r2) ** 2 + 2.0 * r1 * r2 * s12 - d12,
        (r2 - r3) ** 2 + 2.0 * r2 * r3 * s23 - d23,
        (r3 - r1) ** 2 + 2.0 * r3 * r1 * s31 - d31,
    )


@njit(cache=True)
def _cosine_law_newton(r1, r2, r3, s12, s23, s31, d12, d23, d31):
    """Eq. (22), r' = r − D⁻¹e, from (r1, r2, r3) (D⁻¹e by Cramer's rule on the sparse D); returns the
    polished (r1, r2, r3) and its max|e|."""
    previous = np.inf
    for _ in range(_P3P_NEWTON_STEPS):
        e0, e1, e2 = _cosine_law_residuals(r1, r2, r3, s12, s23, s31, d12, d23, d31)
        # D = [[a, b, 0], [0, c, d], [g, 0, h]], ∂e_ij/∂r_i = 2(r_i − r_j) + 2 r_j s_ij
        a, b = 2.0 * (r1 - r2) + 2.0 * r2 * s12, 2.0 * (r2 - r1) + 2.0 * r1 * s12
        c, d = 2.0 * (r2 - r3) + 2.0 * r3 * s23, 2.0 * (r3 - r2) + 2.0 * r2 * s23
        g, h = 2.0 * (r1 - r3) + 2.0 * r3 * s31, 2.0 * (r3 - r1) + 2.0 * r1 * s31
        det = a * c * h + b * d * g
        if det == 0.0 or not np.isfinite(det):
            break
        step1 = (e0 * c * h - b * e1 * h + b * d * e2) / det
        step2 = (a * e1 * h - a * d * e2 + e0 * d * g) / det
        step3 = (a * c * e2 + b * g * e1 - c * g * e0) / det
        if not (np.isfinite(step1) and np.isfinite(step2) and np.isfinite(step3)):
            break
        r1, r2, r3 = r1 - step1, r2 - step2, r3 - step3
        # converged to working precision: a step of rounding size, or a small step no smaller than the
        # last (Newton's steps shrink, quadratically or at a near-double root by half, until rounding)
        size, magnitude = max(abs(step1), abs(step2), abs(step3)), max(abs(r1), abs(r2), abs(r3))
        if size <= _ROUNDING_STEP * magnitude or (size >= previous and size <= _SMALL_STEP * magnitude):
            break
        previous = size
    e0, e1, e2 = _cosine_law_residuals(r1, r2, r3, s12, s23, s31, d12, d23, d31)
    return r1, r2, r3, max(abs(e0), abs(e1), abs(e2))


@njit(cache=True)
def _grunert_quartic(s12, s23, s31, rho_12, rho, quartic):
    """The quartic in w = v − 1 of :func:`p3p_leg_lengths_kernel` into ``quartic`` (5,), lowest first."""
    c23 = 1.0 - s23
    K0, K1, K2 = 2.0 * s31, 2.0 * s31, 1.0
    N0, N1, N2 = -rho * K0, 2.0 - rho * K1, 1.0 - rho * K2
    D0, D1 = 2.0 * (s12 - s23), 2.0 * c23
    M0, M1, M2 = N0 - D0, N1 - D1, N2  # Nu − Du
    # (Nu − Du)² + 2 s12 Nu Du − ρ12 Du² K, collected by powers of w
    quartic[0] = M0 * M0 + 2.0 * s12 * N0 * D0 - rho_12 * D0 * D0 * K0
    quartic[1] = (M0 * M1 + M1 * M0 + 2.0 * s12 * N0 * D1 + 2.0 * s12 * N1 * D0) - (
        rho_12 * D0 * D0 * K1 + rho_12 * D0 * D1 * K0 + rho_12 * D1 * D0 * K0
    )
    quartic[2] = (M0 * M2 + M1 * M1 + M2 * M0 + 2.0 * s12 * N1 * D1 + 2.0 * s12 * N2 * D0) - (
        rho_12 * D0 * D0 * K2 + rho_12 * D0 * D1 * K1 + rho_12 * D1 * D0 * K1 + rho_12 * D1 * D1 * K0
    )
    quartic[3] = (M1 * M2 + M2 * M1 + 2.0 * s12 * N2 * D1) - (
        rho_12 * D0 * D1 * K2 + rho_12 * D1 * D0 * K2 + rho_12 * D1 * D1 * K1
    )
    quartic[4] = M2 * M2 - rho_12 * D1 * D1 * K2
    return N0, N1, N2, D0, D1


@njit(cache=True, error_model="numpy")
def p3p_leg_lengths_kernel(s12, s23, s31, d12, d23, d31, out):
    """Every positive solution (r1, r2, r3) of eqs. (21) for one triangle.

    ``s`` are 1 − cos of the angles between the rays, ``d`` the squared
    sides (pairs (1,2), (2,3), (3,1)). ``out`` (P3P_CANDIDATES, 3) receives
    the distinct solutions, best converged first; returns their count.

    With r2 = u r1, r3 = v r1, w = v − 1, x = u − 1, K = 1 + v² − 2v cos31
    = w² + 2 s31 w + 2 s31 and r1² = d31/K:
      (A) (u − v)² + 2uv s23 = (d23/d31) K
      (B) x² + 2 s12 x + 2 s12 = (d12/d31) K
    (A) − (B) is linear in u: x = (Nu − Du)/Du with Nu = w² + 2w − ρK,
    ρ = (d23 − d12)/d31, and Du = 2 c23 w + 2(s12 − s23); substituting into
    (B)·Du² gives the quartic in w
      (Nu − Du)² + 2 s12 Nu Du − (d12/d31) K Du² = 0,
    the classical quartic (Grunert 1841) shifted to w = v − 1, where far
    targets put its roots (v ≈ 1) and where its coefficients carry no
    cancellation. Every root's real part is a candidate (a near-double root
    comes out as a complex pair; where the roots' cover is not tight, the
    real roots of the quartic and of its derivative found by bisection too),
    each with every x the equations allow —
    the ratio above, both roots of (B), both roots of (A): where two
    solutions share v, Du → 0 and only (B) separates them. Each candidate is
    polished by Newton on the full system and kept if it converges to a
    positive point with vanishing residuals.
    """
    rho_12 = d12 / d31
    rho_23 = d23 / d31
    rho = (d23 - d12) / d31
    quartic = np.empty(5)
    N0, N1, N2, D0, D1 = _grunert_quartic(s12, s23, s31, rho_12, rho, quartic)
    roots = np.empty(4, dtype=np.complex128)
    cover = np.empty(4)
    degree, tight = _polynomial_roots(quartic, roots, cover)
    candidates = np.empty(_MAX_W)  # every root's real part; where the cover is loose, the real axis's too
    n_candidates = 0
    for i in range(4):
        candidates[n_candidates] = roots[i].real
        n_candidates += 1
    if not tight:
        n_candidates += _real_axis_candidates(quartic, degree, candidates[n_candidates:])

    scale_sq = max(d12, d23, d31)
    same_start = _P3P_SAME_START * np.sqrt(scale_sq)
    kept = np.empty((_MAX_STARTS, 4))  # converged candidates: r1, r2, r3, residual, in polishing order
    starts = np.empty((_MAX_STARTS, 3))  # the starts polished
    n_kept = n_starts = 0
    x = np.empty(5)
    sin_sq_12 = s12 * (2.0 - s12)
    sin_sq_23 = s23 * (2.0 - s23)
    for i in range(n_candidates):
        w = candidates[i]
        if not np.isfinite(w):
            continue
        v = 1.0 + w
        k_w = w * w + 2.0 * s31 * (w + 1.0)
        if not k_w > 0.0:
            continue
        r1 = np.sqrt(d31 / k_w)
        du = D0 + D1 * w
        nu = N0 + w * (N1 + w * N2)
        x[0] = (nu - du) / du if du != 0.0 else np.nan
        root_b = np.sqrt(max(rho_12 * k_w - sin_sq_12, 0.0))
        x[1], x[2] = -s12 + root_b, -s12 - root_b
        root_a = np.sqrt(max(rho_23 * k_w - v * v * sin_sq_23, 0.0))
        x[3], x[4] = w - v * s23 + root_a, w - v * s23 - root_a
        for j in range(5):
            if not np.isfinite(x[j]):
                continue
            a1, a2, a3 = r1, (1.0 + x[j]) * r1, v * r1
            if not _new_start(a1, a2, a3, starts, n_starts, kept, n_kept, same_start):
                continue
            starts[n_starts, 0], starts[n_starts, 1], starts[n_starts, 2] = a1, a2, a3
            n_starts += 1
            b1, b2, b3, residual = _cosine_law_newton(a1, a2, a3, s12, s23, s31, d12, d23, d31)
            residual /= scale_sq
            if b1 > 0.0 and b2 > 0.0 and b3 > 0.0 and residual <= _P3P_RESIDUAL_TOLERANCE:
                kept[n_kept, 0], kept[n_kept, 1], kept[n_kept, 2], kept[n_kept, 3] = b1, b2, b3, residual
                n_kept += 1
    return _distinct_solutions(kept, n_kept, _P3P_DISTINCT_TOLERANCE * np.sqrt(scale_sq), out)


@njit(cache=True)
def _new_start(r1, r2, r3, starts, n_starts, kept, n_kept, same_start):
    """Whether Newton from (r1, r2, r3) can find anything new: False when it is bit for bit a polished
    start (``starts[:n_starts]``), or within ``same_start`` (max-norm, mm) of a kept solution."""
    for k in range(n_starts):
        if r1 == starts[k, 0] and r2 == starts[k, 1] and r3 == starts[k, 2]:
            return False
    for k in range(n_kept):
        if max(abs(r1 - kept[k, 0]), abs(r2 - kept[k, 1]), abs(r3 - kept[k, 2])) <= same_start:
            return False
    return True


@njit(cache=True)
def _distinct_solutions(kept, n_kept, tolerance, out):
    """The kept candidates (rows r1, r2, r3, residual) best converged first (it stands for its cluster; a
    stable insertion sort), those within ``tolerance`` (max-norm, mm) of one already out dropped; returns
    their count."""
    for k in range(1, n_kept):  # stable insertion sort by residual
        row0, row1, row2, row3 = kept[k, 0], kept[k, 1], kept[k, 2], kept[k, 3]
        slot = k
        while slot > 0 and kept[slot - 1, 3] > row3:
            for q in range(4):
                kept[slot, q] = kept[slot - 1, q]
            slot -= 1
        kept[slot, 0], kept[slot, 1], kept[slot, 2], kept[slot, 3] = row0, row1, row2, row3
    count = 0
    for k in range(n_kept):
        distinct = True
        for q in range(count):
            if max(abs(kept[k, 0] - out[q, 0]), abs(kept[k, 1] - out[q, 1]), abs(kept[k, 2] - out[q, 2])) <= tolerance:
                distinct = False
                break
        if distinct and count < out.shape[0]:
            out[count, 0], out[count, 1], out[count, 2] = kept[k, 0], kept[k, 1], kept[k, 2]
            count += 1
    return count


@njit(cache=True, parallel=True)
def p3p_leg_lengths_batch_kernel(one_minus_cosines, distances_sq, out, counts):
    """``p3p_leg_lengths_kernel`` over trials: one_minus_cosines, distances_sq (B, 3); out (B, P3P_CANDIDATES, 3)."""
    for b in prange(one_minus_cosines.shape[0]):
        counts[b] = p3p_leg_lengths_kernel(
            one_minus_cosines[b, 0],
            one_minus_cosines[b, 1],
            one_minus_cosines[b, 2],
            distances_sq[b, 0],
            distances_sq[b, 1],
            distances_sq[b, 2],
            out[b],
        )
