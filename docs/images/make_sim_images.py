"""Regenerate the simulator pictures in docs/images (run from the repository root):

    python docs/images/make_sim_images.py

- sim_frame.png: frame 36 of the paper's default scene (RGB as the Kinect delivers it);
- sim_depth.png: its measured depth (from the raw readings; black = no reading);
- sim_contact_sheet.png: frames 0, 14, 29, 43, 58, 72 over their depth;
- sim_animation.gif: the 73 frames (every 3rd, quarter size);
- sim_random_scenes.png: six random scenes (first and last frame);
- sim_shapes.png: samples of the 1000-image shape protocol (cylinders, boxes, spheres) and masks.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from dkpos.geometry.camera import raw_to_depth  # noqa: E402
from dkpos.sim import Renderer, SceneBatch, ShapeSampleDataset, default_scene, sample_scenes  # noqa: E402
from dkpos.sim.preview import depth_to_color, write_animation, write_contact_sheet  # noqa: E402

OUT = Path(__file__).resolve().parent


def main() -> None:
    torch.set_num_threads(1)
    scene = default_scene()
    renderer = Renderer()
    seq = renderer.render_sequence(SceneBatch.from_scenes([scene]), generator=torch.Generator().manual_seed(0))
    Image.fromarray(seq.rgb[0, 36].permute(1, 2, 0).numpy()).save(OUT / "sim_frame.png")
    Image.fromarray(depth_to_color(raw_to_depth(seq.raw_depth[0, 36, 0], seq.camera))).save(OUT / "sim_depth.png")
    write_contact_sheet(seq, OUT / "sim_contact_sheet.png")
    write_animation(seq, OUT / "sim_animation.gif", step=3, scale=4)

    scenes = sample_scenes(6, seed=1)
    batch = SceneBatch.from_scenes(scenes)
    first = renderer.render(batch, batch.trajectory[:, 0])
    last = renderer.render(batch, batch.trajectory[:, -1])
    rows = [np.concatenate([f.rgb[i].permute(1, 2, 0).numpy()[::2, ::2] for i in range(6)], 1) for f in (first, last)]
    Image.fromarray(np.concatenate(rows, 0)).save(OUT / "sim_random_scenes.png")

    ds = ShapeSampleDataset(seed=0)
    picks = [i * 20 + v for i, v in zip(range(0, 30, 3), range(0, 20, 2))]  # ten cylinders
    picks += [600 + i * 20 + v for i, v in zip(range(10), range(0, 20, 2))]  # ten boxes
    picks += [800 + i * 20 + v for i, v in zip(range(10), range(0, 20, 2))]  # ten spheres
    tiles = [ds[i]["image"].permute(1, 2, 0).numpy() for i in picks]
    masks = [np.repeat(ds[i]["mask"].permute(1, 2, 0).numpy().astype(np.uint8) * 255, 3, 2) for i in picks]
    rows = []
    for k in range(3):
        rows.append(np.concatenate(tiles[10 * k : 10 * k + 10], 1))
        rows.append(np.concatenate(masks[10 * k : 10 * k + 10], 1))
    Image.fromarray(np.concatenate(rows, 0)).save(OUT / "sim_shapes.png")


if __name__ == "__main__":
    main()
