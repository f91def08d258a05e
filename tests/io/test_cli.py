import argparse
from pathlib import Path

import pytest
import torch

from dkpos.config import ConfigError
from dkpos.io import RecordingError, write_recording
from dkpos.io.cli import add_input_arguments, input_config, read_inputs
from tests.io.helpers import make_sequence

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "io.yaml"


def parse(argv, multiple=False):
    p = argparse.ArgumentParser()
    add_input_arguments(p, multiple=multiple)
    return p.parse_args(argv)


def test_one_input(tmp_path, seq):
    write_recording(seq, tmp_path, "freenect")
    args = parse(["--input", str(tmp_path), "--io-config", str(CONFIG), "--io-set", "fps=10", "--start", "1"])
    out = read_inputs(args)
    assert out.batch_size == 1 and out.num_frames == 4 and out.fps == 10.0
    assert torch.equal(out.raw_depth, seq.raw_depth[:1, 1:])
    assert input_config(parse(["--format", "tum"])).format == "tum"


def test_several_inputs(tmp_path):
    a, b = make_sequence(B=1, T=5), make_sequence(B=1, T=3, seed=1)
    pa, pb = write_recording(a, tmp_path / "a"), write_recording(b, tmp_path / "b")
    out = read_inputs(parse(["--input", str(pa), str(pb), "--length", "max"], multiple=True))
    assert out.batch_size == 2 and out.num_frames == 5 and out.meta["frame_valid"].sum() == 8
    assert read_inputs(parse(["--input", str(pa), str(pb), "--length", "2"], multiple=True)).num_frames == 2
    with pytest.raises(ValueError, match="--length"):
        read_inputs(parse(["--input", str(pa), str(pb), "--length", "long"], multiple=True))


def test_errors(tmp_path):
    with pytest.raises(ValueError, match="--input"):
        read_inputs(parse([]))
    with pytest.raises(RecordingError, match="does not exist"):
        read_inputs(parse(["--input", str(tmp_path / "none")]))
    with pytest.raises(ConfigError, match="fsp"):
        read_inputs(parse(["--input", str(tmp_path), "--io-set", "fsp=3"]))
