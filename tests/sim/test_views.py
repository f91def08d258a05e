"""The pipeline's view of the target (TargetViewDataset) and the features the shipped model trains on."""

import pytest
import torch

from dkpos.pipeline.commands_classifier import pipeline_view_features
from dkpos.pipeline.config import PipelineConfig
from dkpos.recognition.datamodule import concat_features
from dkpos.sim import Instance, Renderer, SceneBatch, SensorModel, sample_scenes
from dkpos.sim.views import TargetViewDataset, target_view_features
from dkpos.vision import segment_target, shape_features


@pytest.fixture(scope="module")
def scenes():
    return sample_scenes(2, seed=77)


def test_crop_is_the_full_frame_there(scenes):
    """Noise-free, the cropped camera renders the full frame's pixels of its window (same rays, same arm)."""
    ideal = SensorModel.ideal()
    ds = TargetViewDataset(scenes=scenes, window=128, sensor=ideal)
    full = Renderer(sensor=ideal)
    batch = SceneBatch.from_scenes(scenes)
    frame = full.render(batch, batch.trajectory[:, 0])
    for i in range(2):
        u0, v0 = ds.origins[i].tolist()
        ref = frame.rgb[i, :, v0 : v0 + 128, u0 : u0 + 128].double()
        assert (ds.images[i].double() - ref).abs().mean() < 0.05
        ref_mask = frame.ground_truth["instance"][i, :, v0 : v0 + 128, u0 : u0 + 128] == int(Instance.TARGET)
        assert (ds.masks[i] ^ ref_mask).sum() <= 2 and int(ref_mask.sum()) > 300
        # the window holds the whole target: no target pixel on its border
        m = ds.masks[i, 0]
        assert not bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())
    assert ds.labels.tolist() == batch.target_class.tolist()
    item = ds[1]
    assert item["image"].shape == (3, 128, 128) and item["mask"].dtype == torch.bool and item["label"] == ds.labels[1]
    with pytest.raises(IndexError):
        ds[2]


def test_bad_arguments(scenes):
    with pytest.raises(ValueError, match="window"):
        TargetViewDataset(scenes=scenes, window=8)
    with pytest.raises(ValueError, match="n"):
        TargetViewDataset(0)
    with pytest.raises(ValueError, match="scenes"):
        TargetViewDataset(scenes=[])


def test_pipeline_features_are_the_pipeline_segmentation_of_the_views(tmp_path):
    data = pipeline_view_features(2, 77, tmp_path, style="batch")
    ds = TargetViewDataset(2, 77)
    cfg = PipelineConfig()
    mask, found, _ = segment_target(ds.images, cfg.vision.segment)
    f, v = shape_features(mask)
    torch.testing.assert_close(data.features, f.to(torch.float64), rtol=0, atol=0)
    assert torch.equal(data.valid, v & found) and torch.equal(data.labels, ds.labels)
    assert len(list(tmp_path.glob("pipeline_features_*.pt"))) == 1
    again = pipeline_view_features(2, 77, tmp_path, style="batch")  # from the cache
    assert torch.equal(again.features, data.features)
    both = concat_features([data, again])
    assert both.features.shape == (4, 7) and both.kind_id.tolist() == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="style"):
        pipeline_view_features(2, 77, tmp_path, style="grid")
    with pytest.raises(TypeError, match="segment"):  # the simulator's source takes the settings from its caller
        target_view_features(2, 77, None)
