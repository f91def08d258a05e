"""The real captures of tests/data/real laid out as the recordings dkpos reads (one frame each)."""

import shutil
from pathlib import Path

from dkpos.geometry.cameras import camera_preset
from dkpos.io import read_recording

REAL = Path(__file__).resolve().parents[1] / "data" / "real"


def real_frames(name, tmp_path):
    """PCL's organized cloud (``"pcl"``), the TUM frame (``"tum"``) or the raw NYU v2 frame (``"nyu"``), copied
    into ``tmp_path`` in its recording layout and read back: a one-frame sequence."""
    if name == "pcl":
        folder = tmp_path / "pcl"
        folder.mkdir()
        shutil.copy(REAL / "pcl-kinect/milk_cartoon_all_small_clorox.pcd", folder / "0.pcd")
        return read_recording(folder)
    if name == "tum":
        folder = tmp_path / "tum"
        (folder / "rgb").mkdir(parents=True)
        (folder / "depth").mkdir()
        shutil.copy(REAL / "open3d-tum/TUM_color.png", folder / "rgb/1.000000.png")
        shutil.copy(REAL / "open3d-tum/TUM_depth.png", folder / "depth/1.000000.png")
        (folder / "rgb.txt").write_text("1.000000 rgb/1.000000.png\n")
        (folder / "depth.txt").write_text("1.000000 depth/1.000000.png\n")
        return read_recording(folder)
    folder = tmp_path / "nyu"
    folder.mkdir()
    shutil.copy(REAL / "open3d-nyu/NYU_depth.pgm", folder / "d-1.000000-0.pgm")
    shutil.copy(REAL / "open3d-nyu/NYU_color.ppm", folder / "r-1.000000-0.ppm")
    (folder / "INDEX.txt").write_text("d-1.000000-0.pgm\nr-1.000000-0.ppm\n")
    return read_recording(folder, camera=camera_preset("nyu_v2"))
