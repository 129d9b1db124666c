"""
Closed-form pose + free zero-skew internals from 5 landmarks (the minimal case of Sec. 2.1).

Five points give the 10 DLT equations of Eq. 1 for the 11 ratios of the 3x4 matrix P, so
P lies in a 2-D null space P = A + lambda B. Zero skew is one more (quartic) equation in
lambda, which closes the system: up to 4 real solutions, each decomposed by RQ. This is the
same count as the paper's 6 invariant equations in 6 pose unknowns (Eq. 6), solved without
iteration; `plausibility.rank_candidates` orders the survivors.
"""

import cmath
import itertools
import math

import numpy as np

from .projective import check_correspondences, decompose_rows, Normalisation, SQRT2, SQRT3
from ..candidate import Candidate
from ..errors import DegenerateConfigurationError, ShapeMismatchError

N_POINTS = 5
# Degeneracy guards in normalised coordinates (RMS radius sqrt(3)), about a micrometre over
# metre-sized landmarks: |det| of every 4x4 homogeneous minor [P 1] below MIN_MINOR means
# all five are coplanar; |(P_b - P_a) x (P_c - P_a)| below it, three are collinear. Nearly
# degenerate sets pass and are merely noise-sensitive, which RANSAC scoring handles.
MIN_MINOR = 1e-5
# A quartic root counts as real when |imag| <= REAL_TOL (1 + |real|).
REAL_TOL = 1e-6
# Newton steps per Ferrari root; a root whose relative backward error still exceeds
# BACKWARD_TOL gets another pass, then np.roots recomputes them all.
NEWTON_STEPS = 1
BACKWARD_TOL = 1e-10
_TRIPLES = tuple(itertools.combinations(range(N_POINTS), 3))


def _normalise(world: list, image: list) -> tuple[list, tuple]:
    """
    Hartley-normalise 5 correspondences in plain floats (cheaper than numpy at this size).

    Returns the normalised world points and (s, (cu, cv), sw, (cx, cy, cz)) of Normalisation.
    """
    xs, ys, zs = zip(*world)
    us, vs = zip(*image)
    cx, cy, cz = sum(xs) / N_POINTS, sum(ys) / N_POINTS, sum(zs) / N_POINTS
    cu, cv = sum(us) / N_POINTS, sum(vs) / N_POINTS
    spread = sum([(x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2 for x, y, z in world])
    spread_px = sum([(u - cu) ** 2 + (v - cv) ** 2 for u, v in image])
    if not (spread > 0.0 and spread_px > 0.0):
        raise DegenerateConfigurationError(
            'the 5 landmarks (or their pixels) all coincide: sample distinct landmarks')
    sw = SQRT3 / math.sqrt(spread / N_POINTS)
    s = SQRT2 / math.sqrt(spread_px / N_POINTS)
    points_n = [[sw * (x - cx), sw * (y - cy), sw * (z - cz)] for x, y, z in world]
    return points_n, (s, (cu, cv), sw, (cx, cy, cz))


def _dlt_rows(points_n: list, norm_scalars: tuple, image: list) -> list:
    """Return the 10 DLT rows u (p3 . X) - p1 . X = 0, v (p3 . X) - p2 . X = 0 (Eq. 1)."""
    s, (cu, cv) = norm_scalars[0], norm_scalars[1]
    rows = []
    for (x, y, z), (u, v) in zip(points_n, image):
        u, v = s * (u - cu), s * (v - cv)
        rows.append([x, y, z, 1.0, 0.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u * z, -u])
        rows.append([0.0, 0.0, 0.0, 0.0, x, y, z, 1.0, -v * x, -v * y, -v * z, -v])
    return rows


def _degeneracy(points: list) -> str:
    """
    Return '' for 5 points in general enough position, else what is wrong with them.

    All five coplanar: the 10 equations only fix the 8-DOF homography, short of the 10
    unknowns. Three collinear: their 6 equations have rank 5, so the null space of the DLT
    system is 3-D instead of 2-D. (Four coplanar is fine: the off-plane point's 2 equations
    plus zero skew complete the count; it is just noisier.) Plain floats: ten tiny
    determinants cost less than one numpy call.
    """
    largest, smallest = 0.0, math.inf
    for i in range(N_POINTS):
        (ax, ay, az), (bx, by, bz), (cx, cy, cz), (dx, dy, dz) = points[:i] + points[i + 1:]
        bx, by, bz, cx, cy, cz = bx - ax, by - ay, bz - az, cx - ax, cy - ay, cz - az
        dx, dy, dz = dx - ax, dy - ay, dz - az
        det = abs(bx * (cy * dz - cz * dy) - by * (cx * dz - cz * dx) + bz * (cx * dy - cy * dx))
        largest, smallest = max(largest, det), min(smallest, det)
    if largest < MIN_MINOR:
        return ('the 5 landmarks are coplanar: coplanar landmarks leave pose + free '
                'internals undetermined (8 DOF homography vs 10 unknowns); add an off-plane '
                "landmark or use model 'focal' or 'calibrated'")
    # A triple with |cross| < eps makes the minors of its two 4-subsets < eps |P_d - P_a|,
    # and |P_d - P_a| <= 2 sqrt(15) after normalisation: no small minor, no collinear triple.
    if smallest >= 8.0 * MIN_MINOR:
        return ''
    for a, b, c in _TRIPLES:
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = points[a], points[b], points[c]
        bx, by, bz, cx, cy, cz = bx - ax, by - ay, bz - az, cx - ax, cy - ay, cz - az
        x, y, z = by * cz - bz * cy, bz * cx - bx * cz, bx * cy - by * cx
        if x * x + y * y + z * z < MIN_MINOR * MIN_MINOR:
            return (f'landmarks {[a, b, c]} are collinear: with free internals the 5-point '
                    'system is then underdetermined; sample 5 landmarks with no 3 on a line')
    return ''


def _ferrari(a3: float, a2: float, a1: float, a0: float) -> list[complex]:
    """Return the 4 roots of the monic x^4 + a3 x^3 + a2 x^2 + a1 x + a0."""
    # Depressed quartic y^4 + p y^2 + q y + r with x = y - a3 / 4.
    sq = a3 * a3
    p = a2 - 0.375 * sq
    q = a1 - 0.5 * a3 * a2 + 0.125 * sq * a3
    r = a0 - 0.25 * a3 * a1 + 0.0625 * sq * a2 - 0.01171875 * sq * sq
    # Resolvent cubic m^3 + p m^2 + (p^2/4 - r) m - q^2/8 = 0 makes
    # (y^2 + p/2 + m)^2 = 2m (y - q / (4m))^2 a perfect square; take its largest root.
    b2, b1, b0 = p, 0.25 * p * p - r, -0.125 * q * q
    pp = b1 - b2 * b2 / 3.0
    qq = 2.0 * b2 ** 3 / 27.0 - b2 * b1 / 3.0 + b0
    disc = cmath.sqrt(0.25 * qq * qq + pp ** 3 / 27.0)
    w = -0.5 * qq + disc if abs(-0.5 * qq + disc) >= abs(-0.5 * qq - disc) else -0.5 * qq - disc
    if w == 0:
        m = -b2 / 3.0 + 0j
    else:
        u = w ** (1.0 / 3.0)
        omega = complex(-0.5, math.sqrt(3.0) / 2.0)
        m = max((u * omega ** k - pp / (3.0 * u * omega ** k) - b2 / 3.0 for k in range(3)),
                key=abs)
    shift = -0.25 * a3
    if m == 0:
        # p = q = r = 0: y^4 = 0.
        roots = [complex(shift)] * 4
    else:
        s = cmath.sqrt(2.0 * m)
        half = 0.5 * p + m
        roots = []
        for sign in (1.0, -1.0):
            # y^2 - sign s y + (p/2 + m + sign q / (2 s)) = 0.
            const = half + sign * q / (2.0 * s)
            root_disc = cmath.sqrt(s * s - 4.0 * const)
            roots.append(shift + 0.5 * (sign * s + root_disc))
            roots.append(shift + 0.5 * (sign * s - root_disc))
    return roots


def _backward_ok(x: complex, a3: float, a2: float, a1: float, a0: float) -> bool:
    """Return True when x is a root of the monic quartic to BACKWARD_TOL relative error."""
    size = abs(x)
    bound = (((size + abs(a3)) * size + abs(a2)) * size + abs(a1)) * size + abs(a0)
    return abs((((x + a3) * x + a2) * x + a1) * x + a0) <= BACKWARD_TOL * bound


def _newton(x: complex, a3: float, a2: float, a1: float, a0: float) -> complex:
    """Polish a root of the monic quartic by NEWTON_STEPS Newton steps."""
    for _ in range(NEWTON_STEPS):
        df = ((4.0 * x + 3.0 * a3) * x + 2.0 * a2) * x + a1
        if df == 0:
            break
        step = ((((x + a3) * x + a2) * x + a1) * x + a0) / df
        if not cmath.isfinite(step):
            break
        x -= step
    return x


def _quartic_roots(c4: float, c3: float, c2: float, c1: float, c0: float) -> list[complex]:
    """
    Return the 4 complex roots of c4 x^4 + ... + c0 (c4 != 0).

    Ferrari in plain floats and cmath: for one quartic several times faster than np.roots,
    which matters in RANSAC. x is first scaled so |c4| = |c0| (balanced root magnitudes),
    and np.roots takes over if any root then fails a backward-error check.
    """
    sigma = (abs(c0) / abs(c4)) ** 0.25 if c0 != 0.0 else 1.0
    lead = c4 * sigma ** 4
    a3, a2, a1, a0 = c3 * sigma ** 3 / lead, c2 * sigma ** 2 / lead, c1 * sigma / lead, c0 / lead
    roots = []
    for y in _ferrari(a3, a2, a1, a0):
        y = _newton(y, a3, a2, a1, a0)
        if not _backward_ok(y, a3, a2, a1, a0):
            y = _newton(y, a3, a2, a1, a0)
            if not _backward_ok(y, a3, a2, a1, a0):
                roots = np.roots([1.0, a3, a2, a1, a0]).astype(complex).tolist()
                break
        roots.append(y)
    return [sigma * y for y in roots]


def _real_roots(roots: list[complex]) -> list[float]:
    """Keep the (nearly) real roots, once each (a near-real conjugate pair counts once)."""
    real = sorted(z.real for z in roots if abs(z.imag) <= REAL_TOL * (1.0 + abs(z.real)))
    unique = []
    for x in real:
        if not unique or abs(x - unique[-1]) > 1e-12 * (1.0 + abs(x)):
            unique.append(x)
    return unique


def _skew_quartic(gram: list) -> list[float]:
    """
    Return ascending coefficients in lambda of the skew of M = A + lambda B (left blocks).

    Zero skew: (m1 x m3) . (m2 x m3) = (m1.m2)(m3.m3) - (m1.m3)(m2.m3) = 0, since for
    M = K R it equals K33^2 K22 K12. Each m_i . m_j is quadratic in lambda, read off the
    Gram matrix of the rows a1..a3, b1..b3, so the quartic's coefficients are exact.
    """
    def dot(i: int, j: int) -> tuple[float, float, float]:
        return gram[i][j], gram[i][3 + j] + gram[3 + i][j], gram[3 + i][3 + j]

    def times(x: tuple, y: tuple) -> list[float]:
        return [x[0] * y[0], x[0] * y[1] + x[1] * y[0], x[0] * y[2] + x[1] * y[1] + x[2] * y[0],
                x[1] * y[2] + x[2] * y[1], x[2] * y[2]]

    first, second = times(dot(0, 1), dot(2, 2)), times(dot(0, 2), dot(1, 2))
    return [x - y for x, y in zip(first, second)]


def solve_minimal5(points_world: np.ndarray, pixels: np.ndarray) -> list[Candidate]:
    """
    Return every zero-skew camera (fx, fy > 0, all points in front) through 5 landmarks.

    Up to 4 candidates, unordered; [] when no root survives (possible with noisy or
    outlying correspondences). Raises TooFewLandmarksError for fewer than 5 points,
    ShapeMismatchError for more or for malformed arrays, NonFiniteInputError for NaN/inf,
    and DegenerateConfigurationError when all five points are coplanar or three are
    collinear.
    """
    points_world, pixels = check_correspondences(points_world, pixels, N_POINTS)
    if len(points_world) != N_POINTS:
        raise ShapeMismatchError(
            f'solve_minimal5 takes exactly 5 landmarks, got {len(points_world)}: use '
            'solve_dlt for 6 or more, or sample 5 of them')
    world, image = points_world.tolist(), pixels.tolist()
    points_n, norm_scalars = _normalise(world, image)
    problem = _degeneracy(points_n)
    if problem:
        raise DegenerateConfigurationError(problem)
    system = np.array(_dlt_rows(points_n, norm_scalars, image))
    norm = Normalisation(*norm_scalars, system[0::2, :3], -system[:, 11].reshape(N_POINTS, 2))
    _, _, vh = np.linalg.svd(system)
    basis = vh[10:12]
    # Gram matrix of the rows a1..a3, b1..b3 of the left 3x3 blocks of A and B.
    blocks = basis.reshape(2, 3, 4)[:, :, :3].reshape(6, 3)
    c0, c1, c2, c3, c4 = _skew_quartic((blocks @ blocks.T).tolist())
    # Solve in lambda (P = A + lambda B) or, when the lambda^4 term is the smaller end, in
    # mu = 1 / lambda (P = mu A + B), so roots near lambda = infinity stay well conditioned.
    reverse = abs(c4) < abs(c0)
    coeffs = (c0, c1, c2, c3, c4) if reverse else (c4, c3, c2, c1, c0)
    if coeffs[0] == 0.0 or not all(math.isfinite(c) for c in coeffs):
        return []
    roots = _real_roots(_quartic_roots(*coeffs))
    if not roots:
        return []
    first_p, second_p = basis.tolist()
    points_h = [p + [1.0] for p in points_n]
    candidates = []
    for x in roots:
        wa, wb = (x, 1.0) if reverse else (1.0, x)
        p = [wa * a + wb * b for a, b in zip(first_p, second_p)]
        candidate = decompose_rows([p[0:4], p[4:8], p[8:12]], norm, points_h)
        if candidate is not None:
            candidates.append(candidate)
    return candidates
