"""Property: moving a target in the image (translation, in-plane rotation) never changes its class.

Closed-form shapes are rasterised here (a pixel belongs to the mask when its centre lies inside the
shape): discs, squares and rectangles 24-56 pixels across at the paper's distances (0.9 and 1.3 m),
each at 100 positions over the 640x480 frame and 12 angles. The default recognizer reads the cluster's
cloud as well: each shape is the silhouette of a closed-form object seen by a pinhole camera
(fx = fy = 525 px) on its optical axis (a ball, a cube or a box seen face-on, an upright cylinder seen
from the side), and a move of the mask in the image goes with the rigid motion of the object that
makes it: the camera's roll by the mask's angle, then its pan and tilt onto the pixel where the mask
now sits. Each mask pixel holds the point of the object that the un-moved camera sees through the
pixel the move takes it from, moved rigidly; the support plane moves with the object.
"""

import math

import pytest
import torch

from dkpos.recognition import load_default_classifier
from dkpos.recognition.rgbd import load_rgbd_classifier
from dkpos.types import TARGET_CLASSES

F = 525.0  # px
CX, CY, W, H = 319.5, 239.5, 640, 480
WIN = 84  # window around each mask: holds the largest shape's diagonal (79 px) at any angle
CHUNK = 400  # moves per batch

#: (name, 2-D shape, its half sizes (px), the object seen, distance (m), class)
SHAPES = (
    ("disc r12 @1.3m", "disc", (12.0, 12.0), "sphere", 1.3, "sphere"),
    ("disc r28 @0.9m", "disc", (28.0, 28.0), "sphere", 0.9, "sphere"),
    ("square 24 @1.3m", "rect", (12.0, 12.0), "cube", 1.3, "box"),
    ("square 56 @0.9m", "rect", (28.0, 28.0), "cube", 0.9, "box"),
    ("rectangle 24x56 box @0.9m", "rect", (12.0, 28.0), "cube", 0.9, "box"),
    ("rectangle 24x56 cylinder @1.3m", "rect", (12.0, 28.0), "cylinder", 1.3, "cylinder"),
    ("rectangle 32x48 cylinder @0.9m", "rect", (16.0, 24.0), "cylinder", 0.9, "cylinder"),
)


def moves(n_pos=100, n_ang=12, seed=0):
    """``(centres (n,2) px, angles (n,) rad)``: every position at every angle; positions uniform over the frame
    (40 px from its border), with sub-pixel offsets."""
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(n_pos, 2, generator=g, dtype=torch.float64) * torch.tensor([W - 80.0, H - 80.0]) + 40.0
    ang = torch.arange(n_ang, dtype=torch.float64) * (2 * math.pi / n_ang)
    return pos.repeat_interleave(n_ang, 0), ang.repeat(n_pos)


def rasterise(kind, half, centres, angles):
    """Masks ``(N,1,WIN,WIN)`` of the shape turned by ``angles`` about its centre at ``centres``, their windows'
    top-left pixels ``(N,2)``, and each pixel's shape coordinates ``(N,WIN,WIN,2)`` (px, about the centre)."""
    origin = torch.floor(centres) - WIN // 2
    r = torch.arange(WIN, dtype=torch.float64)
    v, u = torch.meshgrid(r, r, indexing="ij")
    du = u[None] + origin[:, 0, None, None] - centres[:, 0, None, None]
    dv = v[None] + origin[:, 1, None, None] - centres[:, 1, None, None]
    c, s = torch.cos(angles)[:, None, None], torch.sin(angles)[:, None, None]
    x, y = c * du + s * dv, -s * du + c * dv  # R(-angle) (p - centre)
    if kind == "disc":
        inside = x * x + y * y <= half[0] ** 2
    else:
        inside = (x.abs() <= half[0]) & (y.abs() <= half[1])
    return inside[:, None], origin, torch.stack([x, y], -1)


def canonical_points(obj, half_px, dist, q):
    """The un-moved camera's view (object on its optical axis): points ``(...,3)`` seen through the shape
    coordinates ``q (...,2)`` (px), NaN where the ray misses, and the table's ``(up (3,), support)``."""
    d = torch.stack([q[..., 0] / F, q[..., 1] / F, torch.ones_like(q[..., 0])], -1)
    a, b = half_px[0] * dist / F, half_px[1] * dist / F  # metres: the shape's half sizes at the object
    centre = torch.tensor([0.0, 0.0, dist], dtype=torch.float64)
    if obj == "sphere":
        bb = (d * centre).sum(-1)
        disc = bb * bb - (d * d).sum(-1) * (dist * dist - a * a)
        t = torch.where(disc >= 0, (bb - disc.clamp_min(0).sqrt()) / (d * d).sum(-1), math.nan)
        el = math.radians(30.0)  # a ball looks the same from any elevation: seen from 30 degrees above
        up = torch.tensor([0.0, -math.cos(el), -math.sin(el)], dtype=torch.float64)
        return d * t[..., None], up, float(up @ centre) - a
    up = torch.tensor([0.0, -1.0, 0.0], dtype=torch.float64)  # seen level: the front of the object
    if obj == "cube":  # a box with a square footprint, seen face-on: its front face
        t = torch.full_like(q[..., 0], dist - a)
        hit = ((d[..., 0] * t).abs() <= a) & ((d[..., 1] * t).abs() <= b)
        return d * torch.where(hit, t, math.nan)[..., None], up, -b
    # an upright cylinder (axis along the image's v), seen from the side
    dd = d[..., 0] ** 2 + 1.0
    disc = dist * dist - dd * (dist * dist - a * a)
    t = torch.where(disc >= 0, (dist - disc.clamp_min(0).sqrt()) / dd, math.nan)
    t = torch.where((d[..., 1] * t).abs() <= b, t, math.nan)
    return d * t[..., None], up, -b


def rotation_to(v):
    """``(N,3,3)`` the smallest rotations taking the optical axis onto the unit vectors ``v (N,3)``."""
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand_as(v)
    axis = torch.linalg.cross(z, v, dim=-1)
    s = axis.norm(dim=-1)
    axis = torch.where(s[:, None] > 1e-12, axis / s.clamp_min(1e-12)[:, None], z)
    K = torch.zeros(v.shape[0], 3, 3, dtype=v.dtype)
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K = K - K.transpose(1, 2)
    c = v[:, 2][:, None, None]
    return torch.eye(3, dtype=v.dtype) + s[:, None, None] * K + (1 - c) * (K @ K)


def moved_views(shape, centres, angles):
    """``(mask (N,1,WIN,WIN), cloud (N,WIN,WIN,3), up (N,3), support (N,))`` of one shape at every move."""
    _, kind, half, obj, dist, _ = shape
    mask, _, q = rasterise(kind, half, centres, angles)
    pts, up0, support = canonical_points(obj, half, dist, q)
    c, s = torch.cos(angles), torch.sin(angles)
    roll = torch.zeros(len(angles), 3, 3, dtype=torch.float64)
    roll[:, 0, 0], roll[:, 0, 1], roll[:, 1, 0], roll[:, 1, 1], roll[:, 2, 2] = c, -s, s, c, 1.0
    ray = torch.stack([(centres[:, 0] - CX) / F, (centres[:, 1] - CY) / F, torch.ones_like(centres[:, 0])], -1)
    M = rotation_to(ray / ray.norm(dim=-1, keepdim=True)) @ roll
    cloud = torch.einsum("nij,nhwj->nhwi", M, pts)
    cloud = torch.where(mask[:, 0, ..., None], cloud, math.nan)
    return mask, cloud, (M @ up0), torch.full((len(angles),), support, dtype=torch.float64)


@pytest.fixture(scope="module")
def rgbd():
    return load_rgbd_classifier()


def chunks(shape):
    """The shape's views at all 1200 moves, ``CHUNK`` at a time."""
    centres, angles = moves()
    for s in range(0, len(angles), CHUNK):
        yield moved_views(shape, centres[s : s + CHUNK], angles[s : s + CHUNK])


def test_the_construction_is_a_rigid_motion_of_one_object():
    # the moved cloud of the ball lies on a sphere of the ball's radius whose centre is at the ball's distance
    # from the camera, on the ray of the pixel the mask's centre sits at; its table plane touches the ball
    centres, angles = moves()
    pick = torch.tensor([0, 37, 555, 1199])
    centres, angles = centres[pick], angles[pick]
    mask, cloud, up, support = moved_views(SHAPES[0], centres, angles)
    _, _, half, _, dist, _ = SHAPES[0]
    r = half[0] * dist / F
    for i in range(len(pick)):
        p = cloud[i][mask[i, 0]]
        p = p[torch.isfinite(p).all(-1)]
        ray = torch.tensor([(centres[i, 0] - CX) / F, (centres[i, 1] - CY) / F, 1.0], dtype=torch.float64)
        c = dist * ray / ray.norm()
        torch.testing.assert_close((p - c).norm(dim=-1), torch.full((len(p),), r, dtype=torch.float64))
        assert float(up[i] @ c) - r == pytest.approx(float(support[i]))
        assert int(mask[i].sum()) == pytest.approx(math.pi * half[0] ** 2, rel=0.1)


@pytest.mark.parametrize("index", range(len(SHAPES)), ids=[s[0] for s in SHAPES])
def test_the_default_recognizer_gives_one_class_at_every_position_and_angle(rgbd, index):
    labels = torch.cat([rgbd.classify_target(*view).label for view in chunks(SHAPES[index])])
    assert labels.numel() == 1200
    expected = TARGET_CLASSES.index(SHAPES[index][5])
    wrong = (labels != expected).nonzero().flatten()
    assert wrong.numel() == 0, f"{wrong.numel()} of {labels.numel()} moves named otherwise: {labels[wrong][:10]}"


def test_the_features_hardly_move(rgbd):
    # in the net's input scale (the min-max scaler maps the training range to [0, 1]), no feature of a
    # shape spreads over more than 15% of that range under the moves (every 10th of the 1200)
    centres, angles = moves()
    centres, angles = centres[::10], angles[::10]
    for shape in SHAPES:
        f, valid = rgbd.extract_features(*moved_views(shape, centres, angles))
        assert valid.all()
        scaled = rgbd.scaler(f)
        lo, hi = scaled.quantile(0.01, dim=0), scaled.quantile(0.99, dim=0)
        spread = dict(zip(rgbd.feature_names, (hi - lo).tolist()))
        bad = {k: round(v, 3) for k, v in spread.items() if v > 0.15}
        assert not bad, f"{shape[0]}: features spread under the moves: {bad}"


def test_the_paper_modes_disc_does_not_depend_on_where_it_sits():
    # the measured defect: a disc of radius 23.5 px at (320, 240) and at (339.3, 242.7) got two classes
    r = torch.arange(480, dtype=torch.float64)
    v, u = torch.meshgrid(r, torch.arange(640, dtype=torch.float64), indexing="ij")
    masks = torch.stack([(u - cu) ** 2 + (v - cv) ** 2 <= 23.5**2 for cu, cv in ((320, 240), (339.3, 242.7))])
    d = load_default_classifier().classify_masks(masks[:, None])
    assert d.label[0] == d.label[1]
