#!/usr/bin/env python
"""Train the paper's 7-20-3-3 BP shape classifier with traingdx on the simulated sample set (or, --rgbd, the RGB-D one).

    python train/train_classifier.py                       # configs/classifier.yaml, the paper's settings
    python train/train_classifier.py --set optim.epochs=2000 --out runs/short
    python train/train_classifier.py --ship                # regenerate the shipped paper-mode model
    python train/train_classifier.py --seeds 0-4           # the same run from 5 initial-weight seeds
    python train/train_classifier.py --rgbd --ship         # regenerate the shipped default (RGB-D) recognizer
    python train/train_classifier.py --rgbd --seeds 0-4    # its seed study (held out and fresh objects)

Prints the confusion matrix and the per-class recognition rates on the
held-out 100 samples, writes Figures 10 (MSE per epoch) and 11 (predicted vs
actual class per test sample), the checkpoint and report.json to the output
folder, and checks robustness on fresh scenes from another seed. Same as
``dkpos train-classifier``.
"""

from __future__ import annotations

import argparse
import sys

from dkpos.pipeline import commands_classifier as commands


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="train_classifier.py", description=__doc__.splitlines()[0])
    commands.add_arguments(parser)
    return commands.main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
