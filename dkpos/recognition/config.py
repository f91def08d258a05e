"""Settings of the classifier and its training (``configs/classifier.yaml`` mirrors them).

Defaults are the paper's values where it gives them (section "Neural network
recognition" and "Target recognition experiment"), MATLAB's traingdx
defaults where it does not, and ours (marked) for the rest.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Literal

from dkpos.config import (
    NON_EMPTY,
    Count,
    Fraction,
    Length,
    NonNegative,
    Positive,
    Range,
    Seed,
    check_fields,
    check_rule,
)

__all__ = ["NetConfig", "OptimConfig", "DataConfig", "RGBDConfig", "ClassifierTrainConfig"]

#: The number of RGB-D features (dkpos.recognition.features3d.RGBD_FEATURE_NAMES), the RGB-D net's input size.
RGBD_NUM_FEATURES = 21


@dataclass
class NetConfig:
    """The BP network and its output coding."""

    # paper: 7 inputs, 20 neurons in the first hidden layer, 3 in the second, 3 outputs; the input is the 7 shape
    # features, each layer at most 4096 units and all of them at most 2^22 weights (the checkpoint's bounds)
    sizes: Annotated[list[int], Range(ge=1, le=4096), Length(min=2, max=17)] = field(
        default_factory=lambda: [7, 20, 3, 3]
    )
    # paper: "a logarithmic characteristic function and 'purelin'", "a linear excitation function" at the output;
    # one per layer
    transfer: list[Literal["logsig", "tansig", "purelin"]] = field(
        default_factory=lambda: ["logsig", "purelin", "purelin"]
    )
    # MATLAB newff's default initnw (Nguyen-Widrow); "torch" for PyTorch's default
    init: Literal["nguyen-widrow", "torch"] = "nguyen-widrow"
    # paper: "The normalized values of the output are 0.1, 0.2 and 1"; "onehot" as the alternative (the paper's
    # "elements of the output vector are {cylinder, square, and spherical}" read as one output per class).
    # Measured (train-classifier --seeds, traingdx, the paper protocol, the rotation-invariant azimuth): "paper"
    # 91.8% held out, the mean of seeds 0-9 (87-96%): its cylinder/box codes are 0.1 apart against 0.8 to the
    # sphere, a direction of the MSE that gradient descent barely moves along in 10,000 epochs (the tall, narrow
    # boxes stay cylinders, in training too); "onehot" 99.2% (seeds 0-4, 98-100%)
    coding: Literal["paper", "onehot"] = "paper"
    # paper: cylinder 0.1, square (box) 0.2, sphere 1.0 (one distinct value per class)
    class_values: Annotated[list[float], Range(), Length(3)] = field(default_factory=lambda: [0.1, 0.2, 1.0])
    # ours: a sample is "recognised" when its score (1 - distance / half-gap to the next code) reaches this
    min_score: Fraction = 0.5

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(self, self.sizes[0] == 7, "sizes", "sizes[0] = 7, the seven shape features")
        weights = sum(a * b + b for a, b in zip(self.sizes[:-1], self.sizes[1:]))
        check_rule(self, weights <= 1 << 22, "sizes", "at most 2^22 weights and biases")
        check_rule(self, len(self.transfer) == len(self.sizes) - 1, ("transfer", "sizes"), "one per layer of sizes")
        check_rule(self, len(set(self.class_values)) == len(self.class_values), "class_values", "distinct values")
        if self.coding == "onehot":
            check_rule(self, self.sizes[-1] == len(self.class_values), "sizes", "one output per class (onehot)")


@dataclass
class OptimConfig:
    """traingdx's parameters and stopping rules."""

    lr: Positive = 0.01  # paper: "The initial learning rate is 0.01"
    lr_inc: Annotated[float, Range(ge=1)] = 1.05  # paper: "The ratio of increase in the learning rate is 1.05"
    lr_dec: Annotated[float, Range(gt=0, le=1)] = 0.7  # paper: "The decrease ratio of the learning rate is 0.7"
    momentum: Fraction = 0.8  # paper: "The momentum constant is set to 0.8"
    max_perf_inc: Annotated[float, Range(ge=1)] = 1.04  # MATLAB traingdx default (not in the paper)
    goal: NonNegative = 1.0e-7  # paper: "The training stops when the MSE reaches 10^-7"
    epochs: Count = 10000  # paper: "The maximum number of iterations is set to 10,000"
    min_grad: NonNegative = 1.0e-5  # MATLAB traingdx default (not in the paper)
    max_fail: Count = 6  # MATLAB default; only used with a validation set (the paper has none)
    # ours: "traingdx" (the paper's parameters above) or "trainlm" (MATLAB newff's default training function,
    # Levenberg-Marquardt; its own mu rules below, goal as above, at most lm_epochs epochs)
    method: Literal["traingdx", "trainlm"] = "traingdx"
    lm_mu: Positive = 1.0e-3  # MATLAB trainlm default
    lm_mu_dec: Annotated[float, Range(gt=0, lt=1)] = 0.1  # MATLAB trainlm default
    lm_mu_inc: Annotated[float, Range(gt=1)] = 10.0  # MATLAB trainlm default
    lm_mu_max: Positive = 1.0e10  # MATLAB trainlm default (> lm_mu)
    lm_epochs: Count = 1000  # MATLAB trainlm default
    lm_min_grad: NonNegative = 1.0e-7  # MATLAB trainlm default

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(self, self.lm_mu_max > self.lm_mu, ("lm_mu_max", "lm_mu"), "lm_mu_max > lm_mu")


@dataclass
class DataConfig:
    """The sample set and its split."""

    seed: Seed = 0  # ours: seed of the simulated paper-protocol sample set (1000 samples: 600/200/200)
    # paper: 30 cylinders, 10 boxes, 10 spheres (None: the simulator's); one count per class, >= 0, not all 0
    kinds_per_class: Annotated[list[int] | None, Range(ge=0), Length(3)] = None
    views: Count | None = None  # paper: 20 viewing angles per object (None: the simulator's)
    # paper: 900 training / 100 test samples (540/180/180, 60/20/20); test + validation below 1
    test_fraction: Annotated[float, Range(ge=0, lt=1)] = 0.1
    val_fraction: Annotated[float, Range(ge=0, lt=1)] = 0.0  # paper: no validation set
    split_seed: Seed = 0  # ours: seed of the stratified split
    cache_dir: Annotated[str | None, NON_EMPTY] = None  # ours: feature cache (default $DKPOS_CACHE or ~/.cache/dkpos)
    use_cache: bool = True  # ours: reuse the extracted features of an unchanged simulator + vision stage
    robustness_seed: Seed | None = 1  # ours: fresh scenes (new sizes, colours, poses, noise) for the robustness check
    robustness_segmented: bool = True  # ours: also classify masks segmented from the fresh RGB images (TargetSegmenter)
    # ours: "protocol": the paper's 1000-sample protocol (the simulator's ShapeSampleDataset, true silhouettes);
    # "pipeline": targets as the positioning pipeline segments them from the first frame of random scenes
    # (the simulator's TargetViewDataset), what the shipped model is trained on
    source: Literal["protocol", "pipeline"] = "protocol"
    # ours: sample_scenes seeds (training), at least one
    pipeline_seeds: Annotated[list[int], Range(ge=0, lt=2**32), Length(min=1)] = field(
        default_factory=lambda: [1000, 1001]
    )
    pipeline_scenes: Count = 1000  # ours: scenes per seed
    # ours: held-out check of a pipeline-trained model: scenes drawn as `dkpos evaluate` draws them (one
    # sample_scenes draw per seed scene_seed(seed, i)); seed 0 = the 256-scene evaluation's scenes; None: skip
    pipeline_eval_seed: Seed | None = 0
    pipeline_eval_scenes: Count = 256

    def __post_init__(self) -> None:
        check_fields(self)
        if self.kinds_per_class is not None:
            check_rule(self, sum(self.kinds_per_class) >= 1, "kinds_per_class", "at least one object kind")
        check_rule(
            self,
            self.test_fraction + self.val_fraction < 1,
            ("test_fraction", "val_fraction"),
            "test_fraction + val_fraction < 1 (some samples left to train on)",
        )


@dataclass
class RGBDConfig:
    """The default recognizer: a net on the RGB-D features of the target cluster (``train-classifier --rgbd``).

    Its data are the simulator's RGB-D target views (``dkpos.sim.views.iter_rgbd_views``: one object on
    a table, anywhere in the Kinect's frame, 0.6-2.5 m, partly occluded, the sensor's depth), their
    features by ``dkpos.recognition.features3d.rgbd_features`` on the ground-truth cluster. The
    weights' seed, the dtype, the split seed, the cache and the output folder are the top-level ones.
    """

    # ours: 21 RGB-D features in, two tansig hidden layers, one linear output per class (one-hot coding)
    sizes: Annotated[list[int], Range(ge=1, le=4096), Length(min=2, max=17)] = field(
        default_factory=lambda: [RGBD_NUM_FEATURES, 32, 16, 3]
    )
    transfer: list[Literal["logsig", "tansig", "purelin"]] = field(
        default_factory=lambda: ["tansig", "tansig", "purelin"]
    )
    # ours: "adam" (full batch, MSE on the one-hot codes, cosine-annealed learning rate) or "traingdx" (the paper's
    # optimizer with its settings, optim.*). Measured on the default views through the realistic sensor: adam
    # (seeds 0-4) 98.92% held out (min 98.75%), 98.19% on fresh objects (min 97.95%), ~25 s a seed. With the
    # clean sensor it was 99.67% / 99.51% (adam), 99.75% / 99.42% (traingdx, seeds 0-2, ~105 s a seed)
    method: Literal["adam", "traingdx"] = "adam"
    lr: Positive = 0.01  # ours: Adam's initial learning rate
    lr_final: Positive = 2.0e-4  # ours: Adam's learning rate at the last epoch (cosine schedule)
    epochs: Count = 3000  # ours: Adam epochs (traingdx: optim.epochs)
    train_seed: Annotated[int, Range(ge=0, lt=2**32)] = 2000  # ours: sample_rgbd_views seed of the training views
    train_views: Count = 8000  # ours: training views (about 1/3 per class)
    test_fraction: Annotated[float, Range(ge=0, lt=1)] = 0.1  # ours: held out of the training views
    fresh_seed: Annotated[int, Range(ge=0, lt=2**32)] | None = (
        3000  # ours: fresh objects from another seed (None: skip)
    )
    fresh_views: Count = 2000  # ours: how many
    render_batch: Count = 32  # ours: views rendered together (windows of similar size)

    def __post_init__(self) -> None:
        check_fields(self)
        check_rule(
            self, self.sizes[0] == RGBD_NUM_FEATURES, "sizes", f"sizes[0] = {RGBD_NUM_FEATURES}, the RGB-D features"
        )
        check_rule(self, self.sizes[-1] == 3, "sizes", "sizes[-1] = 3, one output per class (one-hot coding)")
        check_rule(self, len(self.transfer) == len(self.sizes) - 1, ("transfer", "sizes"), "one per layer of sizes")
        weights = sum(a * b + b for a, b in zip(self.sizes[:-1], self.sizes[1:]))
        check_rule(self, weights <= 1 << 22, "sizes", "at most 2^22 weights and biases")
        check_rule(self, self.lr_final <= self.lr, ("lr_final", "lr"), "lr_final <= lr")


@dataclass
class ClassifierTrainConfig:
    """Everything ``train/train_classifier.py`` (``dkpos train-classifier``) needs."""

    net: NetConfig = field(default_factory=NetConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    data: DataConfig = field(default_factory=DataConfig)
    rgbd: RGBDConfig = field(default_factory=RGBDConfig)  # the default recognizer (train-classifier --rgbd)
    seed: Seed = 0  # ours: seed of the initial weights (the shipped model's)
    dtype: Literal["float64", "float32"] = "float64"  # MATLAB computes in double
    engine: Literal["lightning", "plain"] = "lightning"  # ours: Lightning Trainer, or the bare train_gdx loop
    steps_per_epoch: Count = 100  # ours: traingdx epochs per Lightning epoch (saves Lightning's per-epoch overhead)
    log_every: Count = 10  # ours: log metrics every this many traingdx epochs
    # ours: torch CPU threads while training (a 7-20-3-3 net gains nothing from more)
    num_threads: Annotated[int, Range(ge=1, le=1024)] = 1
    out_dir: Annotated[str, NON_EMPTY] = "runs/classifier"  # ours: checkpoint, figures, report
    figures: bool = True  # write Figures 10 and 11
    progress: bool = True  # show a progress bar

    def __post_init__(self) -> None:
        check_fields(self)
