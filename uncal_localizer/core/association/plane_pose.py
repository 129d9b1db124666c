"""
The pose of a camera of known focal length from the homography of a planar group (IPPE).

The cold start's rough pose of a five-point hypothesis. Infinitesimal plane-based pose
estimation (Collins and Bartoli, IJCV 2014) takes the rotation from the homography's
first-order part at the group's centroid, which five points fix well, and leaves two
rotations that first order cannot tell apart; the homography's Gram-Schmidt
decomposition used before leaned on its perspective part, which a small or distant group
leaves ill-determined, and its errors grew fast with a wrong focal length. Measured on
every true hypothesis of bench.anonymous's rooms (scratch scripts outside the tree), the
frame's true landmarks predicted within 32 px of their detections: M = 1,000, seed 19,
10.3 of 12 on average against 7.7 at the true focal length, 9.2 against 3.8 at 1.25 x it,
and within 16 px 9.4 against 4.2; M = 100, seed 21, 10 or more in 92 % of the hypotheses
against 82 % (87 % against 78 % at 1.25 x). The rotation itself is not closer (median
6.8 against 4.6 degrees there): what the ranking and the first matches need is the
landmarks' predicted pixels.
"""

import numpy as np

from .rough_pose import resolved_translations


def ippe_poses(src: np.ndarray, hc: np.ndarray, solvable: np.ndarray, f: np.ndarray,
               origins: np.ndarray, bases: np.ndarray) -> tuple:
    """
    Return (rotation (h, 3, 3), translation (h, 3), f (h,), valid (h,)) per hypothesis.

    ``src`` (h, k, 2): the group's plane coordinates; ``hc`` (h, 3, 3): the homography
    from them to pixels relative to the principal point; ``f`` (h,): the focal length
    (square pixels); ``origins`` (h, 3) and ``bases`` (h, 3, 3) (rows e1, e2, normal):
    each plane's frame in the world. World to camera: X_cam = R X + t. Invalid: an
    unsolvable homography, or a group not in front of the camera.

    Of the two rotations, the one whose projection of the group (with the first-order
    translation, the centroid at depth 1 / gamma on its ray) lies nearer the homography's
    images is kept; the translation is then the least-squares one (``resolved_translations``:
    the group put on those images). Choosing after the least-squares translation instead
    gave the same predictions (11.2 against 11.15 of 12 true landmarks within 32 px, bench
    rooms, M = 100, seed 21) at twice the cost. Component arrays (h,) throughout:
    batched 3 x 3 products were 12 x slower at h = 50,000.
    """
    h = len(f)
    if not h:
        return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool)
    cx, cy = src[:, :, 0].mean(axis=1), src[:, :, 1].mean(axis=1)
    g = [[hc[:, i, j] for j in range(3)] for i in range(3)]
    with np.errstate(divide='ignore', invalid='ignore', over='ignore'):
        # The homography from centroid-centred plane coordinates to normalised image
        # coordinates, scaled to n22 = 1; (v0, v1) is the centroid's image.
        n22 = g[2][0] * cx + g[2][1] * cy + g[2][2]
        fz = f * n22
        n00, n01 = g[0][0] / fz, g[0][1] / fz
        n10, n11 = g[1][0] / fz, g[1][1] / fz
        n20, n21 = g[2][0] / n22, g[2][1] / n22
        v0 = (g[0][0] * cx + g[0][1] * cy + g[0][2]) / fz
        v1 = (g[1][0] * cx + g[1][1] * cy + g[1][2]) / fz
        # Jacobian of the homography at the centroid (Collins and Bartoli, Eq. 8).
        j00, j01 = n00 - n20 * v0, n01 - n21 * v0
        j10, j11 = n10 - n20 * v1, n11 - n21 * v1
        # Rv takes the optical axis to the centroid's ray t = (v0, v1, 1) / s.
        s = np.sqrt(1.0 + v0 * v0 + v1 * v1)
        tx, ty, tz = v0 / s, v1 / s, 1.0 / s
        rv00, rv01, rv02 = 1.0 - tx * tx / (1.0 + tz), -tx * ty / (1.0 + tz), tx
        rv10, rv11, rv12 = rv01, 1.0 - ty * ty / (1.0 + tz), ty
        rv20, rv21, rv22 = -tx, -ty, tz
        # B = [I | -v] Rv[:, :2]; A = B^-1 J is the top 2 x 2 block of the plane's
        # rotation in Rv's frame over the centroid's depth (A's largest singular value).
        b00, b01 = rv00 - v0 * rv20, rv01 - v0 * rv21
        b10, b11 = rv10 - v1 * rv20, rv11 - v1 * rv21
        det_b = b00 * b11 - b01 * b10
        a00, a01 = (b11 * j00 - b01 * j10) / det_b, (b11 * j01 - b01 * j11) / det_b
        a10, a11 = (b00 * j10 - b10 * j00) / det_b, (b00 * j11 - b10 * j01) / det_b
        frob = a00 * a00 + a01 * a01 + a10 * a10 + a11 * a11
        det_a = a00 * a11 - a01 * a10
        gamma = np.sqrt(0.5 * (frob + np.sqrt(np.maximum(frob * frob - 4.0 * det_a * det_a,
                                                         0.0))))
        r00, r01, r10, r11 = a00 / gamma, a01 / gamma, a10 / gamma, a11 / gamma
        # The third row (b1, b2) completes r's columns to orthonormal 3-vectors:
        # b b^T = I - r^T r; its two signs are the two poses first order allows.
        m00 = 1.0 - r00 * r00 - r10 * r10
        m01 = -(r00 * r01 + r10 * r11)
        m11 = 1.0 - r01 * r01 - r11 * r11
        q1 = np.sqrt(np.maximum(m00, 0.0))
        q2 = np.where(m01 >= 0.0, 1.0, -1.0) * np.sqrt(np.maximum(m11, 0.0))
        depth = 1.0 / gamma
        first = (depth * v0, depth * v1, depth)  # the centroid in the camera, to first order
        image = _homography_images(g, src)
        rv = ((rv00, rv01, rv02), (rv10, rv11, rv12), (rv20, rv21, rv22))
        best = None
        for sign in (1.0, -1.0):
            c0 = (r00, r10, sign * q1)
            c1 = (r01, r11, sign * q2)
            c2 = (c0[1] * c1[2] - c0[2] * c1[1], c0[2] * c1[0] - c0[0] * c1[2],
                  c0[0] * c1[1] - c0[1] * c1[0])
            cols = (c0, c1, c2)
            # P = Rv [c0 c1 c2]: camera from the centroid-centred plane frame.
            p = [[rv[i][0] * cols[j][0] + rv[i][1] * cols[j][1] + rv[i][2] * cols[j][2]
                  for j in range(3)] for i in range(3)]
            error = _disagreement(p, first, src, cx, cy, f, image)
            if best is not None:
                better = error < best[1]
                p = [[np.where(better, p[i][j], best[0][i][j]) for j in range(3)]
                     for i in range(3)]
                error = np.where(better, error, best[1])
            best = (p, error)
        p = best[0]
        # The translation that puts the group on the homography's images, P held.
        local = np.zeros(src.shape[:2] + (3,))
        local[:, :, 0], local[:, :, 1] = src[:, :, 0] - cx[:, None], src[:, :, 1] - cy[:, None]
        tp, own = resolved_translations(np.stack([np.stack(row, axis=1) for row in p], axis=1),
                                        f, local, np.stack(image, axis=2))
        tp = tuple(tp.T)
        # R = P basis; t = t_p - P (c, 0) - R origin.
        b = [[bases[:, k, j] for j in range(3)] for k in range(3)]
        rows = [[p[i][0] * b[0][j] + p[i][1] * b[1][j] + p[i][2] * b[2][j] for j in range(3)]
                for i in range(3)]
        rotation = np.stack([np.stack(row, axis=1) for row in rows], axis=1)
        translation = np.column_stack([
            tp[i] - p[i][0] * cx - p[i][1] * cy
            - (rows[i][0] * origins[:, 0] + rows[i][1] * origins[:, 1]
               + rows[i][2] * origins[:, 2]) for i in range(3)])
    valid = (solvable & np.isfinite(own) & np.isfinite(translation).all(axis=1)
             & np.isfinite(rotation).all(axis=(1, 2)))
    return rotation, translation, f, valid


def _homography_images(g: list, src: np.ndarray) -> tuple:
    """Return the homography's images (u, v) (h, k) of the plane coordinates ``src``."""
    x, y = src[:, :, 0], src[:, :, 1]
    w = g[2][0][:, None] * x + g[2][1][:, None] * y + g[2][2][:, None]
    return ((g[0][0][:, None] * x + g[0][1][:, None] * y + g[0][2][:, None]) / w,
            (g[1][0][:, None] * x + g[1][1][:, None] * y + g[1][2][:, None]) / w)


def _disagreement(p: list, tp: tuple, src: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                  f: np.ndarray, image: tuple) -> np.ndarray:
    """Return (h,) the squared pixel distances of the pose's images from ``image``, summed."""
    x, y = src[:, :, 0] - cx[:, None], src[:, :, 1] - cy[:, None]
    cam = [p[i][0][:, None] * x + p[i][1][:, None] * y + tp[i][:, None] for i in range(3)]
    scale = f[:, None] / cam[2]
    error = np.sum((cam[0] * scale - image[0]) ** 2 + (cam[1] * scale - image[1]) ** 2,
                   axis=1)
    # A pose that puts a point behind the camera loses to one that does not.
    return np.where(np.isfinite(error) & np.all(cam[2] > 0.0, axis=1), error, np.inf)
