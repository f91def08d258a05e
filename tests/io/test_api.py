import argparse
import importlib
import inspect
import pkgutil
import textwrap
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import dkpos.io
from dkpos.config import load_config
from dkpos.geometry.camera import KinectV1
from dkpos.io import (
    FORMATS,
    Recording,
    RecordingError,
    RecordingWarning,
    detect_format,
    formats,
    iter_frames,
    open_recording,
    read_batch,
    read_recording,
    stack_sequences,
    write_recording,
)
from dkpos.io.cli import add_input_arguments, input_config
from dkpos.io.config import RecordingConfig
from dkpos.io.formats import RecordingFormat, registry
from dkpos.io.recording import FrameRef
from dkpos.types import RGBDSequence
from tests.io.helpers import assert_same_depth, make_sequence

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "io.yaml"


# Every registered format (dkpos.io.formats.FORMAT_MODULES) runs the tests below: a new format is tested
# by registering it.
REGISTERED = list(registry().values())
WRITABLE = [f for f in REGISTERED if f.write is not None]


def test_the_registry_is_every_format_module():
    assert FORMATS == tuple(f.name for f in REGISTERED) and FORMATS[:4] == ("native", "freenect", "tum", "pcd")
    declared = {}
    for m in pkgutil.iter_modules(dkpos.io.__path__):
        module = importlib.import_module(f"dkpos.io.{m.name}")
        if isinstance(getattr(module, "FORMAT", None), RecordingFormat):
            declared[module.__name__] = module.FORMAT
    assert set(declared) <= set(formats.FORMAT_MODULES), "a format module that is not in FORMAT_MODULES"
    assert all(declared[m] is registry()[declared[m].name] for m in declared)


@pytest.mark.parametrize("fmt", WRITABLE, ids=[f.name for f in WRITABLE])
def test_write_then_read_any_format(tmp_path, fmt):
    seq = make_sequence(B=1)
    seq.raw_depth = seq.raw_depth.clamp(400, 1000)  # expressible in TUM's metric depth too
    assert write_recording(seq, tmp_path, fmt.name) == tmp_path
    assert fmt.detect(tmp_path)
    assert detect_format(tmp_path) == fmt.name, "an earlier format of the registry claims this format's folders"
    for back in (read_recording(tmp_path), read_recording(tmp_path, fmt.name)):
        assert torch.equal(back.rgb, seq.rgb)
        assert_same_depth(back, seq, fmt.name)
        assert back.meta["format"] == fmt.name
    rec = fmt.open(tmp_path)
    assert isinstance(rec, Recording) and rec.format == fmt.name and len(rec) == seq.num_frames
    with pytest.raises(ValueError, match="format: expected one of"):
        write_recording(seq, tmp_path / "x", "bag")
    with pytest.raises(ValueError, match="format: expected one of"):
        read_recording(tmp_path, "bag")


@pytest.mark.parametrize("fmt", WRITABLE, ids=[f.name for f in WRITABLE])
def test_config_and_command_line_accept_any_format(tmp_path, fmt):
    assert fmt.options <= set(inspect.signature(fmt.open).parameters), "options the opener does not take"
    assert {"on_error", "num_workers"} <= fmt.options
    write_recording(make_sequence(B=1), tmp_path, fmt.name)
    cfg = RecordingConfig(format=fmt.name, on_error="raise", num_workers=1)
    rec = open_recording(tmp_path, config=cfg)  # only the settings the format takes are passed on
    assert rec.format == fmt.name and rec.on_error == "raise" and rec.num_workers == 1
    parser = argparse.ArgumentParser()
    add_input_arguments(parser)
    assert input_config(parser.parse_args(["--format", fmt.name])).format == fmt.name
    (tmp_path / "empty").mkdir()
    assert not fmt.detect(tmp_path / "empty")


def test_a_format_is_one_module_and_one_registry_line(tmp_path, monkeypatch):
    """A read-only format declared in a module of its own and added to FORMAT_MODULES: detected, opened, read."""
    (tmp_path / "toy_format.py").write_text(
        textwrap.dedent(
            """
            from pathlib import Path

            from dkpos.geometry.camera import KinectV1
            from dkpos.io.formats import RecordingFormat, reader
            from dkpos.io.frames import FrameRef
            from dkpos.io.images import read_png_rgb, read_png_u16
            from dkpos.io.recording import Recording


            def is_toy(folder):
                return (folder / "TOY").is_file()


            def open_toy(folder, camera=None, *, on_error="skip", num_workers=None):
                folder = Path(folder)
                rgb = sorted((folder / "rgb").glob("*.png"))
                refs = [FrameRef(p, folder / "depth" / p.name, i / 10) for i, p in enumerate(rgb)]
                camera = camera or KinectV1(width=16, height=12)
                return Recording(folder, "toy", refs, read_png_rgb, read_png_u16, camera, 10.0,
                                 on_error=on_error, num_workers=num_workers)


            FORMAT = RecordingFormat("toy", is_toy, open_toy, marker="TOY")
            read_toy = reader("toy")
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(formats, "FORMAT_MODULES", (*formats.FORMAT_MODULES, "toy_format"))
    registry.cache_clear()
    try:
        seq = make_sequence(B=1)
        folder = write_recording(seq, tmp_path / "rec", "native")
        (folder / "sequence.json").rename(folder / "TOY")
        assert detect_format(folder) == "toy"
        back = read_recording(folder)
        assert back.meta["format"] == "toy" and back.fps == 10.0 and torch.equal(back.rgb, seq.rgb)
        assert torch.equal(importlib.import_module("toy_format").read_toy(folder, start=1).rgb, seq.rgb[:, 1:])
        assert open_recording(folder, config=RecordingConfig(fps=5.0, on_error="raise")).on_error == "raise"
        with pytest.raises(ValueError, match="'toy' is read only"):
            write_recording(seq, tmp_path / "out", "toy")
        with pytest.raises(RecordingError, match=r"no sequence.json, INDEX.txt, .*, TOY\)"):
            detect_format(tmp_path)
    finally:
        registry.cache_clear()


def test_a_format_declaration_is_checked():
    with pytest.raises(ValueError, match="other than 'auto'"):
        RecordingFormat("auto", bool, open_recording)
    assert RecordingFormat("x", bool, lambda folder, camera=None, *, a=1, **kw: None).options == {"a"}


def test_iter_frames_streams_what_read_returns(tmp_path, seq):
    write_recording(seq, tmp_path, "freenect")
    frames = list(iter_frames(tmp_path, start=1, stop=4))
    assert [f.index for f in frames] == [1, 2, 3]
    for f in frames:
        assert f.rgb.shape == (3, 12, 16) and f.raw_depth.shape == (1, 12, 16) and f.raw_depth.dtype == torch.int64
        assert torch.equal(f.rgb, seq.rgb[0, f.index]) and torch.equal(f.raw_depth, seq.raw_depth[0, f.index])
        assert torch.equal(f.ground_truth["q"], seq.ground_truth["q"][0, f.index])
        assert f.timestamp == pytest.approx(f.index / 30)


def test_streaming_decodes_only_a_bounded_window_ahead():
    """A 1000-frame recording streamed lazily: the decoder runs only a few frames ahead of the consumer."""
    decoded = []
    lock = threading.Lock()

    def rgb(path):
        with lock:
            decoded.append(int(path.stem))
        return np.full((2, 3, 3), int(path.stem) % 256, np.uint8)

    def depth(path):
        return np.full((2, 3), int(path.stem) % 2048, np.uint16)

    refs = [FrameRef(Path(f"{i}.x"), Path(f"{i}.y"), i / 30.0) for i in range(1000)]
    rec = Recording(Path("mem"), "native", refs, rgb, depth, KinectV1(width=3, height=2), 30.0, num_workers=2)
    it = rec.frames()
    first = [next(it) for _ in range(3)]
    assert [f.index for f in first] == [0, 1, 2]
    assert len(decoded) <= 3 + 2 * rec.num_workers
    it.close()
    windows = list(rec.chunks(4, step=2, stop=11))
    assert [w.meta["frame_indices"].tolist() for w in windows] == [
        [0, 1, 2, 3],
        [2, 3, 4, 5],
        [4, 5, 6, 7],
        [6, 7, 8, 9],
        [8, 9, 10],
    ]
    for w in windows:
        idx = w.meta["frame_indices"]
        assert torch.equal(w.raw_depth[0, :, 0, 0, 0], idx)
        assert torch.equal(w.timestamps[0], idx.double() / 30)
    assert [w.num_frames for w in rec.chunks(5, stop=10)] == [5, 5]
    assert [w.meta["frame_indices"].tolist() for w in rec.chunks(2, step=3, stop=7)] == [[0, 1], [3, 4], [6]]
    with pytest.raises(ValueError, match="length"):
        next(rec.chunks(0))


def test_chunks_skip_corrupt_frames(tmp_path, seq):
    write_recording(seq, tmp_path, "native")
    (tmp_path / "rgb" / "000002.png").write_bytes(b"")
    rec = open_recording(tmp_path)
    with pytest.warns(RecordingWarning):
        windows = list(rec.chunks(2))
    assert [w.meta["frame_indices"].tolist() for w in windows] == [[0, 1], [3, 4]]
    assert torch.equal(windows[1].ground_truth["q"], seq.ground_truth["q"][:1, 3:5])
    assert rec.skipped[0]["frame"] == 2


def test_read_batch_equal_lengths(tmp_path):
    seq = make_sequence(B=3, timestamps=True)
    paths = [write_recording(seq, tmp_path / str(b), "native", b) for b in range(3)]
    batch = read_batch(paths)
    assert batch.rgb.shape == (3, 5, 3, 12, 16)
    assert torch.equal(batch.rgb, seq.rgb) and torch.equal(batch.raw_depth, seq.raw_depth)
    assert torch.equal(batch.timestamps, seq.timestamps)
    for k, v in seq.ground_truth.items():
        assert torch.equal(batch.ground_truth[k].nan_to_num(-1), v.nan_to_num(-1)), k
    assert batch.meta["frame_valid"].all() and batch.meta["frame_valid"].shape == (3, 5)
    assert [m["source"] for m in batch.meta["sequences"]] == [str(p) for p in paths]
    with pytest.raises(TypeError, match="single path"):
        read_batch(paths[0])


def test_read_batch_unequal_lengths(tmp_path):
    a, b = make_sequence(B=1, T=5, seed=1), make_sequence(B=1, T=3, seed=2)
    pa, pb = write_recording(a, tmp_path / "a"), write_recording(b, tmp_path / "b")
    with pytest.raises(ValueError, match=r"T = \[5, 3\]"):
        read_batch([pa, pb])
    trimmed = read_batch([pa, pb], length="min")
    assert trimmed.num_frames == 3 and torch.equal(trimmed.rgb[0], a.rgb[0, :3])
    assert trimmed.timestamps is None and trimmed.meta["frame_valid"].all()
    padded = read_batch([pa, pb], length="max")
    assert padded.num_frames == 5
    valid = padded.meta["frame_valid"]
    assert valid.tolist() == [[True] * 5, [True, True, True, False, False]]
    assert torch.equal(padded.rgb[1, :3], b.rgb[0]) and torch.equal(padded.rgb[1, 3], b.rgb[0, 2])
    assert torch.equal(padded.raw_depth[1, 4], b.raw_depth[0, 2])
    assert torch.equal(padded.ground_truth["q"][1, 3:], b.ground_truth["q"][0, [2, 2]])
    assert torch.equal(padded.ground_truth["tc_base"][1], b.ground_truth["tc_base"][0])
    torch.testing.assert_close(padded.timestamps[1], torch.arange(5, dtype=torch.float64) / 30)
    fixed = read_batch([pa, pb], length=4)
    assert fixed.num_frames == 4 and fixed.meta["frame_valid"].sum().item() == 7


def test_stack_sequences_checks():
    a = make_sequence(B=1)
    with pytest.raises(ValueError, match="image size"):
        stack_sequences([a, make_sequence(B=1, H=8)])
    with pytest.raises(ValueError, match="camera differs"):
        stack_sequences([a, make_sequence(B=1, camera=KinectV1(fx=1.0, width=16, height=12))])
    c = make_sequence(B=1)
    c.fps = 15.0
    with pytest.raises(ValueError, match="fps 15.0 differs"):
        stack_sequences([a, c])
    with pytest.raises(ValueError, match="at least one"):
        stack_sequences([])
    with pytest.raises(ValueError, match="length"):
        stack_sequences([a], length="longest")
    d = make_sequence(B=1)
    del d.ground_truth["q"]
    out = stack_sequences([a, d])
    assert "q" not in out.ground_truth and out.meta["dropped_ground_truth"] == ["q"]
    e = RGBDSequence(a.rgb, a.raw_depth, a.camera, ground_truth={"q": torch.zeros(1, 5, 7)})
    with pytest.raises(ValueError, match=r"ground_truth\['q'\] shapes differ"):
        stack_sequences([make_sequence(B=1), e])


def test_config_drives_the_reader(tmp_path, seq):
    write_recording(seq, tmp_path, "freenect", sidecar=False)
    cfg = load_config(RecordingConfig, CONFIG, ["fps=12.5", "camera.fx=100.0", "camera.width=16", "camera.height=12"])
    rec = open_recording(tmp_path, config=cfg)
    assert rec.fps == 12.5 and rec.camera.fx == 100.0 and rec.format == "freenect"
    assert open_recording(tmp_path, config=cfg, fps=7.0).fps == 7.0  # explicit wins
    cfg.on_error = "raise"
    (tmp_path / "d-9.000000-9.pgm").write_bytes(b"")
    with pytest.raises(RecordingError, match="not listed"):
        open_recording(tmp_path, config=cfg)
    with pytest.raises(TypeError, match="config"):
        open_recording(tmp_path, config={"fps": 3})


def test_unknown_folder(tmp_path):
    with pytest.raises(RecordingError, match="cannot tell the recording format"):
        read_recording(tmp_path)
    (tmp_path / "d-1.0-1.pgm").write_bytes(b"")
    with pytest.raises(RecordingError, match="INDEX.txt: missing"):
        read_recording(tmp_path)


def test_recording_argument_checks(tmp_path, seq):
    write_recording(seq, tmp_path)
    rec = open_recording(tmp_path)
    with pytest.raises(IndexError):
        rec[5]
    with pytest.raises(TypeError, match="start"):
        rec.read(start=1.5)
    with pytest.raises(RecordingError, match="no frames in"):
        rec.read(start=5)
    with pytest.raises(ValueError, match="on_error"):
        open_recording(tmp_path, on_error="ignore")
    with pytest.raises(ValueError, match="num_workers"):
        open_recording(tmp_path, num_workers=0)
    with pytest.raises(TypeError, match="camera"):
        open_recording(tmp_path, camera="kinect")
    write_recording(seq, tmp_path / "f", "freenect")
    with pytest.raises(ValueError, match="max_time_difference"):
        open_recording(tmp_path / "f", max_time_difference=-1)
    with pytest.raises(ValueError, match="fps"):
        open_recording(tmp_path / "f", fps=0)
    with pytest.raises(TypeError, match="unexpected keyword"):
        open_recording(tmp_path / "f", depth_scale=5000.0)  # a TUM option
    assert "frames=5" in repr(rec)


def test_warnings_are_recording_warnings(tmp_path, seq):
    write_recording(seq, tmp_path)
    (tmp_path / "depth" / "000000.png").write_bytes(b"junk")
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        read_recording(tmp_path)
    assert any(issubclass(x.category, RecordingWarning) and "000000.png" in str(x.message) for x in w)


@settings(max_examples=40, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 6), min_size=1, max_size=4),
    mode=st.one_of(st.sampled_from(["min", "max"]), st.integers(1, 8)),
)
def test_stack_sequences_trim_pad_property(lengths, mode):
    seqs = [make_sequence(B=1, T=t, H=3, W=4, seed=i) for i, t in enumerate(lengths)]
    out = stack_sequences(seqs, mode)
    T = min(lengths) if mode == "min" else max(lengths) if mode == "max" else mode
    assert out.rgb.shape == (len(lengths), T, 3, 3, 4) and out.raw_depth.shape == (len(lengths), T, 1, 3, 4)
    valid = out.meta["frame_valid"]
    for b, s in enumerate(seqs):
        n = min(s.num_frames, T)
        assert valid[b].tolist() == [True] * n + [False] * (T - n)
        assert torch.equal(out.rgb[b, :n], s.rgb[0, :n]) and torch.equal(out.raw_depth[b, :n], s.raw_depth[0, :n])
        # padding repeats the last real frame (no motion for frame differencing) and its truth row
        assert bool((out.rgb[b, n:] == s.rgb[0, n - 1]).all())
        assert bool((out.ground_truth["q"][b, n:] == s.ground_truth["q"][0, n - 1]).all())
        assert torch.equal(out.ground_truth["tc_base"][b], s.ground_truth["tc_base"][0])
        times = out.times()[b]
        assert bool((times[1:] > times[:-1]).all())
