"""Settings of the classifier and its training (``configs/classifier.yaml`` mirrors them).

Defaults are the paper's values where it gives them (section "Neural network
recognition" and "Target recognition experiment"), MATLAB's traingdx
defaults where it does not, and ours (marked) for the rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

__all__ = ["NetConfig", "OptimConfig", "DataConfig", "ClassifierTrainConfig"]


@dataclass
class NetConfig:
    """The BP network and its output coding."""

    # paper: 7 inputs, 20 neurons in the first hidden layer, 3 in the second, 3 outputs
    sizes: list[int] = field(default_factory=lambda: [7, 20, 3, 3])
    # paper: "a logarithmic characteristic function and 'purelin'", "a linear excitation function" at the output
    transfer: list[str] = field(default_factory=lambda: ["logsig", "purelin", "purelin"])
    # MATLAB newff's default initnw (Nguyen-Widrow); "torch" for PyTorch's default
    init: Literal["nguyen-widrow", "torch"] = "nguyen-widrow"
    # paper: "The normalized values of the output are 0.1, 0.2 and 1"; "onehot" as the alternative (the paper's
    # "elements of the output vector are {cylinder, square, and spherical}" read as one output per class).
    # Measured (train-classifier --seeds 0-4, traingdx, the paper protocol): "paper" 94.0% held out (90-98%;
    # seed 0 is the best of 10 seeds, whose mean is 93.5%): its cylinder/box codes are 0.1 apart against 0.8 to
    # the sphere, a direction of the MSE that gradient descent barely moves along in 10,000 epochs (the tall,
    # narrow boxes stay cylinders, in training too); "onehot" 99.0% (98-100%)
    coding: Literal["paper", "onehot"] = "paper"
    # paper: cylinder 0.1, square (box) 0.2, sphere 1.0
    class_values: list[float] = field(default_factory=lambda: [0.1, 0.2, 1.0])
    # ours: a sample is "recognised" when its score (1 - distance / half-gap to the next code) reaches this
    min_score: float = 0.5


@dataclass
class OptimConfig:
    """traingdx's parameters and stopping rules."""

    lr: float = 0.01  # paper: "The initial learning rate is 0.01"
    lr_inc: float = 1.05  # paper: "The ratio of increase in the learning rate is 1.05"
    lr_dec: float = 0.7  # paper: "The decrease ratio of the learning rate is 0.7"
    momentum: float = 0.8  # paper: "The momentum constant is set to 0.8"
    max_perf_inc: float = 1.04  # MATLAB traingdx default (not in the paper)
    goal: float = 1.0e-7  # paper: "The training stops when the MSE reaches 10^-7"
    epochs: int = 10000  # paper: "The maximum number of iterations is set to 10,000"
    min_grad: float = 1.0e-5  # MATLAB traingdx default (not in the paper)
    max_fail: int = 6  # MATLAB default; only used with a validation set (the paper has none)
    # ours: "traingdx" (the paper's parameters above) or "trainlm" (MATLAB newff's default training function,
    # Levenberg-Marquardt; its own mu rules below, goal as above, at most lm_epochs epochs)
    method: Literal["traingdx", "trainlm"] = "traingdx"
    lm_mu: float = 1.0e-3  # MATLAB trainlm default
    lm_mu_dec: float = 0.1  # MATLAB trainlm default
    lm_mu_inc: float = 10.0  # MATLAB trainlm default
    lm_mu_max: float = 1.0e10  # MATLAB trainlm default
    lm_epochs: int = 1000  # MATLAB trainlm default
    lm_min_grad: float = 1.0e-7  # MATLAB trainlm default


@dataclass
class DataConfig:
    """The sample set and its split."""

    seed: int = 0  # ours: seed of the simulated paper-protocol sample set (1000 samples: 600/200/200)
    kinds_per_class: list[int] | None = None  # paper: 30 cylinders, 10 boxes, 10 spheres (None: the simulator's)
    views: int | None = None  # paper: 20 viewing angles per object (None: the simulator's)
    test_fraction: float = 0.1  # paper: 900 training / 100 test samples (540/180/180, 60/20/20)
    val_fraction: float = 0.0  # paper: no validation set
    split_seed: int = 0  # ours: seed of the stratified split
    cache_dir: str | None = None  # ours: feature cache (default $DKPOS_CACHE or ~/.cache/dkpos)
    use_cache: bool = True  # ours: reuse the extracted features of an unchanged simulator + vision stage
    robustness_seed: int | None = 1  # ours: fresh scenes (new sizes, colours, poses, noise) for the robustness check
    robustness_segmented: bool = True  # ours: also classify masks segmented from the fresh RGB images (TargetSegmenter)
    # ours: "protocol": the paper's 1000-sample protocol (dkpos.sim.ShapeSampleDataset, true silhouettes);
    # "pipeline": targets as the positioning pipeline segments them from the first frame of random scenes
    # (dkpos.recognition.datamodule.pipeline_view_features), what the shipped model is trained on
    source: Literal["protocol", "pipeline"] = "protocol"
    pipeline_seeds: list[int] = field(default_factory=lambda: [1000, 1001])  # ours: sample_scenes seeds (training)
    pipeline_scenes: int = 1000  # ours: scenes per seed
    # ours: held-out check of a pipeline-trained model: scenes drawn as `dkpos evaluate` draws them (one
    # sample_scenes draw per seed scene_seed(seed, i)); seed 0 = the 256-scene evaluation's scenes; None: skip
    pipeline_eval_seed: int | None = 0
    pipeline_eval_scenes: int = 256


@dataclass
class ClassifierTrainConfig:
    """Everything ``train/train_classifier.py`` (``dkpos train-classifier``) needs."""

    net: NetConfig = field(default_factory=NetConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    data: DataConfig = field(default_factory=DataConfig)
    seed: int = 0  # ours: seed of the initial weights (the shipped model's)
    dtype: Literal["float64", "float32"] = "float64"  # MATLAB computes in double
    engine: Literal["lightning", "plain"] = "lightning"  # ours: Lightning Trainer, or the bare train_gdx loop
    steps_per_epoch: int = 100  # ours: traingdx epochs per Lightning epoch (saves Lightning's per-epoch overhead)
    log_every: int = 10  # ours: log metrics every this many traingdx epochs
    num_threads: int = 1  # ours: torch CPU threads while training (a 7-20-3-3 net gains nothing from more)
    out_dir: str = "runs/classifier"  # ours: checkpoint, figures, report
    figures: bool = True  # write Figures 10 and 11
    progress: bool = True  # show a progress bar
