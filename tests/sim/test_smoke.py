import torch

from dkpos.sim import Instance, Renderer, SceneBatch


def test_render_default_scene_small(paper_scene, small_camera):
    batch = SceneBatch.from_scenes([paper_scene])
    r = Renderer(camera=small_camera)
    f = r.render(batch, paper_scene.trajectory[:1], generator=torch.Generator().manual_seed(0))
    assert f.rgb.shape == (1, 3, 120, 160) and f.rgb.dtype == torch.uint8
    assert f.raw_depth.shape == (1, 1, 120, 160) and f.raw_depth.dtype == torch.int64
    inst = f.ground_truth["instance"]
    for k in (Instance.TARGET, Instance.ARM, Instance.GRIPPER, Instance.TABLE):
        assert (inst == k).any(), k
