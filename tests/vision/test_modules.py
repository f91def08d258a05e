from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from dkpos.config import ConfigError, load_config
from dkpos.vision import (
    MotionConfig,
    MotionDetector,
    SegmentConfig,
    ShapeFeatures,
    TargetSegmenter,
    VisionConfig,
    shape_features,
    to_gray,
)

ROOT = Path(__file__).resolve().parents[2]


def _moving_square_sequence(rng, t=6, h=40, w=48):
    frames = np.full((t, h, w, 3), 60, np.uint8)
    frames += rng.integers(0, 3, frames.shape, dtype=np.uint8)  # sensor noise below the threshold
    texture = rng.integers(0, 256, (12, 12, 3), dtype=np.uint8)  # a textured object: differences inside it too
    for i in range(t):
        frames[i, 10:22, 4 + 4 * i : 16 + 4 * i] = texture
    return frames


def _opencv_motion(frames, cfg: MotionConfig):
    gray = [cv2.medianBlur(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), cfg.median_ksize) for f in frames]
    el = np.ones((cfg.morph_ksize, cfg.morph_ksize), np.uint8)
    c = int(np.floor(255 * cfg.threshold))
    out = []
    for i in range(1, len(frames) - 1):
        d1 = cv2.absdiff(gray[i], gray[i - 1]) > c
        d2 = cv2.absdiff(gray[i + 1], gray[i]) > c
        m = (d1 & d2).astype(np.uint8)
        for op in cfg.morphology:
            m = cv2.morphologyEx(m, {"open": cv2.MORPH_OPEN, "close": cv2.MORPH_CLOSE}[op], el)
        out.append(m > 0)
    return np.stack(out)


def test_motion_detector_matches_the_opencv_chain(rng):
    frames = np.stack([_moving_square_sequence(rng), _moving_square_sequence(rng)])
    det = MotionDetector()
    ours = det(torch.from_numpy(frames).permute(0, 1, 4, 2, 3))
    assert ours.shape == (2, 4, 1, 40, 48) and ours.dtype == torch.bool
    for b in range(2):
        np.testing.assert_array_equal(ours[b, :, 0].numpy(), _opencv_motion(frames[b], MotionConfig()))
    assert ours.any()


def test_motion_detector_soft_converges_and_has_gradients(rng):
    frames = torch.from_numpy(_moving_square_sequence(rng, t=4, h=24, w=32)).permute(0, 3, 1, 2)[None]
    x = frames.double() / 255
    hard = MotionDetector(morphology=())(x).double()
    errs = [(MotionDetector(morphology=(), temperature=t)(x) - hard).abs().mean().item() for t in (1e-2, 1e-4, 1e-9)]
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-4
    xr = x.clone().requires_grad_(True)
    MotionDetector(temperature=0.01)(xr).sum().backward()
    assert torch.isfinite(xr.grad).all() and xr.grad.abs().sum() > 0


def _scene(rng, b=2, h=48, w=64):
    img = np.full((b, h, w, 3), 40, np.uint8)
    img += rng.integers(0, 6, img.shape, dtype=np.uint8)
    img[0, 12:36, 20:44] = (220, 210, 200)  # box
    yy, xx = np.mgrid[:h, :w]
    img[1][(yy - 24) ** 2 + (xx - 30) ** 2 <= 100] = (230, 230, 230)  # sphere-like disc
    return img


def _opencv_segment(img, cfg: SegmentConfig):
    g = cv2.medianBlur(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cfg.median_ksize)
    el = np.ones((cfg.morph_ksize, cfg.morph_ksize), np.uint8)
    for op in cfg.morphology:
        g = cv2.morphologyEx(g, {"open": cv2.MORPH_OPEN, "close": cv2.MORPH_CLOSE}[op], el)
    e = cv2.Canny(g, cfg.canny_low, cfg.canny_high)
    f = cv2.addWeighted(g, cfg.fusion_alpha, e, cfg.fusion_beta, 0)
    _, m = cv2.threshold(f, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return lab == big


def test_target_segmenter_matches_the_opencv_chain(rng):
    img = _scene(rng)
    seg = TargetSegmenter()
    ours = seg(torch.from_numpy(img).permute(0, 3, 1, 2))
    assert ours.shape == (2, 1, 48, 64) and ours.dtype == torch.bool
    for b in range(2):
        np.testing.assert_array_equal(ours[b, 0].numpy(), _opencv_segment(img[b], SegmentConfig()))
    feats, valid = ShapeFeatures()(ours)
    assert valid.all()
    torch.testing.assert_close(feats, shape_features(ours)[0])
    assert feats[0, 2] > 500 and abs(feats[0, 5] - 1) < 0.1  # a square region: flatness ~ 1


def test_target_segmenter_other_modes(rng):
    img = torch.from_numpy(_scene(rng)).permute(0, 3, 1, 2)
    gray = to_gray(img)
    for kw in ({"threshold": "fixed", "fixed_threshold": 100.0}, {"threshold": "adaptive"}, {"invert": True}):
        m = TargetSegmenter(**kw)(gray)
        assert m.dtype == torch.bool and m.shape == (2, 1, 48, 64) and m.any()
    x = img.double() / 255
    hard = TargetSegmenter(threshold="fixed", fixed_threshold=100.0)(x).double()
    soft = TargetSegmenter(threshold="fixed", fixed_threshold=100.0, temperature=1e-6)(x)
    assert soft.dtype == torch.float64 and (soft - hard).abs().mean() < 1e-3
    xr = x.clone().requires_grad_(True)
    TargetSegmenter(threshold="fixed", fixed_threshold=100.0, temperature=0.05)(xr).sum().backward()
    assert torch.isfinite(xr.grad).all() and xr.grad.abs().sum() > 0


def test_config_yaml_mirrors_the_dataclass():
    # configs/pipeline.yaml's vision section: the paper's motion masks (VisionConfig's defaults) and the run's
    # segmentation (PipelineConfig().vision.segment, checked in tests/test_config.py), not the generic one
    path = ROOT / "configs" / "pipeline.yaml"
    cfg = load_config(VisionConfig, path, section="vision")
    assert cfg.motion == VisionConfig().motion and cfg.centroid_polarity == VisionConfig().centroid_polarity
    cfg = load_config(VisionConfig, path, ["motion.threshold=0.02"], section="vision")
    assert cfg.motion.threshold == 0.02
    assert MotionDetector.from_config(cfg.motion).threshold == 0.02
    with pytest.raises(ConfigError):
        load_config(VisionConfig, path, ["segment.threshold=mean"], section="vision")


def test_module_errors():
    with pytest.raises(ValueError, match="frames"):
        MotionDetector()(torch.zeros(1, 2, 1, 4, 4))
    with pytest.raises(ValueError, match="frames"):
        MotionDetector()(torch.zeros(1, 3, 2, 4, 4))
    with pytest.raises(ValueError, match="morphology"):
        MotionDetector(morphology=("blur",))
    with pytest.raises(ValueError, match="image"):
        TargetSegmenter()(torch.zeros(3, 4, 4))
