import subprocess
import sys
import time

from dkpos.cli import COMMANDS, main


def test_import_is_fast_and_light():
    code = (
        "import time, sys; t = time.perf_counter(); import dkpos, dkpos.cli; "
        "print(time.perf_counter() - t); "
        "print(any(m.split('.')[0] in ('open3d', 'matplotlib') for m in sys.modules))"
    )
    start = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert float(out[0]) < 2.0, out
    assert out[1] == "False", "import dkpos pulled in open3d or matplotlib"
    assert time.perf_counter() - start < 10


def test_stage_imports_do_not_load_open3d_or_matplotlib():
    code = (
        "import sys, dkpos.geometry, dkpos.kinematics, dkpos.vision, dkpos.tracking, dkpos.recognition, dkpos.sim; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'open3d', 'matplotlib'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]"


def test_help_lists_subcommands(capsys):
    assert main([]) == 0
    text = capsys.readouterr().out
    for name in ("run", "evaluate", "render", "train-classifier", "bench"):
        assert name in text and name in COMMANDS


def test_console_script_help():
    exe = __import__("pathlib").Path(sys.executable).parent / "dkpos"
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, check=True).stdout
    assert "train-classifier" in out
