"""Damage one file of a recording at random: the reader either returns frames that are exactly the
ones the undamaged recording gives (and reports the others) or raises RecordingError; nothing else escapes."""

import shutil
import warnings

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dkpos.io import FORMATS, RecordingError, read_recording, write_recording
from tests.io.helpers import make_sequence

SEQ = make_sequence(B=1, T=4, H=5, W=6, seed=7)
SEQ.raw_depth = SEQ.raw_depth.clamp(400, 1000)  # expressible in TUM's metric depth as well


@pytest.fixture(scope="module")
def originals(tmp_path_factory):
    root = tmp_path_factory.mktemp("orig")
    folders = {fmt: write_recording(SEQ, root / fmt, fmt) for fmt in FORMATS}
    return {fmt: (folder, read_recording(folder)) for fmt, folder in folders.items()}


damage = st.sampled_from(["truncate", "delete", "append", "garbage", "empty"])


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fmt=st.sampled_from(FORMATS), pick=st.integers(0, 10**6), how=damage, where=st.floats(0, 1))
def test_damaged_recordings_fail_cleanly(tmp_path_factory, originals, fmt, pick, how, where):
    folder = tmp_path_factory.mktemp("fuzz") / fmt
    original, whole = originals[fmt]
    shutil.copytree(original, folder)
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    victim = files[pick % len(files)]
    data = victim.read_bytes()
    if how == "truncate":
        victim.write_bytes(data[: int(where * len(data))])
    elif how == "delete":
        victim.unlink()
    elif how == "append":
        victim.write_bytes(data + b"\x00junk\n")
    elif how == "garbage":
        victim.write_bytes(bytes((i * 37 + 11) % 256 for i in range(max(1, int(where * 64)))))
    else:
        victim.write_bytes(b"")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            seq = read_recording(folder)
        except RecordingError as e:
            assert str(folder) in str(e) or victim.name in str(e)
            return
    # every frame returned is one of the undamaged recording's, bit for bit
    t = torch.round(seq.times()[0] * 30).long()
    assert torch.equal(seq.rgb[0], SEQ.rgb[0, t])
    ref = whole.metric_depth()[0, t] if seq.raw_depth is None else SEQ.raw_depth[0, t]
    got = seq.metric_depth()[0] if seq.raw_depth is None else seq.raw_depth[0]
    assert torch.equal(got.nan_to_num(-1.0), ref.nan_to_num(-1.0))
    if "q" in seq.ground_truth:
        assert torch.equal(seq.ground_truth["q"][0], SEQ.ground_truth["q"][0, t])
    assert seq.num_frames + len(seq.meta["skipped_frames"]) <= SEQ.num_frames
