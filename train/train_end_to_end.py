#!/usr/bin/env python
"""Train the positioning chain end to end and run the miscalibration experiment.

    python train/train_end_to_end.py                           # configs/end_to_end.yaml
    python train/train_end_to_end.py --quick                   # a tiny run to check the setup
    python train/train_end_to_end.py training.max_epochs=20 --output runs/e2e

A pipeline whose camera is off by 3 cm and 3 degrees and whose thresholds are off by 50% is
trained on simulated sequences (Lightning: progress bar, CSV logs, checkpoints), the learned
values are written back into the hard pipeline, and the well-calibrated, mis-calibrated and
trained pipelines are compared on held-out scenes, open loop (EEC/TC estimation errors) and closed
loop (the final true error). Same as ``dkpos train-end-to-end``.
"""

from __future__ import annotations

import argparse
import sys

from dkpos.pipeline import commands_train


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="train_end_to_end.py", description=__doc__.splitlines()[0])
    commands_train.add_arguments(parser)
    return commands_train.main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
