"""Motion masks to the particle filter's observations: the largest blob's centroid, hard and soft."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dkpos.tracking import ParticleFilter, ParticleFilterConfig
from dkpos.vision import observations_from_masks


def test_the_filter_tracks_the_largest_blob_centroid():
    from skimage.measure import label, regionprops

    gen = torch.Generator().manual_seed(0)
    b, t, h, w = 2, 6, 40, 56
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    masks = torch.zeros(b, t, 1, h, w, dtype=torch.bool)
    for i in range(b):
        for k in range(t):
            cu, cv = 10 + 4 * k + 3 * i, 12 + 2 * k
            masks[i, k, 0] = (xx - cu) ** 2 + (yy - cv) ** 2 <= 16  # the moving blob
            masks[i, k, 0] |= (xx - 50) ** 2 + (yy - 35) ** 2 <= 2  # a smaller distractor
    masks[1, 2] = False  # no motion in this frame
    masks |= torch.rand(masks.shape, generator=gen) > 0.995  # specks
    pf = ParticleFilter(ParticleFilterConfig(num_particles=10))
    res = pf(*observations_from_masks(masks), generator=torch.Generator().manual_seed(1))
    ref = np.zeros((b, t, 2))
    ref_ok = np.zeros((b, t), dtype=bool)
    for i in range(b):
        for k in range(t):
            lab = label(masks[i, k, 0].numpy(), connectivity=2)
            props = regionprops(lab)
            if props:
                big = max(props, key=lambda p: (p.area, -p.label))
                ref[i, k] = big.centroid[::-1]  # (row, col) -> (u, v)
                ref_ok[i, k] = True
    np.testing.assert_array_equal(res.observed.numpy(), ref_ok)
    np.testing.assert_allclose(res.observations.numpy()[ref_ok], ref[ref_ok], atol=1e-5)
    again = pf(torch.from_numpy(ref).float(), torch.from_numpy(ref_ok), generator=torch.Generator().manual_seed(1))
    np.testing.assert_allclose(res.center.numpy(), again.center.numpy(), atol=1e-4)
    with pytest.raises(ValueError, match="masks"):
        observations_from_masks(torch.zeros(2, 3, 4, 4, dtype=torch.bool))
    with pytest.raises(TypeError, match="masks"):
        observations_from_masks(torch.zeros(1, 2, 1, 4, 4, dtype=torch.int64))


def test_soft_masks_give_gradients_to_the_observation():
    h, w = 24, 24
    yy, xx = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    logits = torch.stack([3.0 - ((xx - 8 - k) ** 2 + (yy - 10) ** 2) / 8.0 for k in range(4)])[None, :, None]
    logits.requires_grad_(True)
    cfg = ParticleFilterConfig(num_particles=8, resampling="ot", resample_threshold=1.0, ot_iterations=10)
    uv, ok = observations_from_masks(torch.sigmoid(logits))
    res = ParticleFilter(cfg)(uv, ok, generator=torch.Generator().manual_seed(0))
    (g,) = torch.autograd.grad(res.center[0, -1, 0], logits)
    assert torch.isfinite(g).all() and float(g.abs().sum()) > 0
