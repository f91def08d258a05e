"""dkpos.vision: the paper's image stages as batched torch code.

Hard mode (bool / uint8, exact against OpenCV and SciPy) and, where a step
thresholds, a soft mode (``temperature=``) that is differentiable and tends to
the hard one as the temperature goes to 0.

- colour: :func:`to_gray`
- filters: :func:`median_blur`, :func:`canny`, :func:`fuse_edges`
- motion: :func:`three_frame_difference`, :func:`motion_masks`
- morphology: :func:`erode`, :func:`dilate`, :func:`opening`, :func:`closing`
- segmentation: :func:`threshold`, :func:`otsu_threshold`, :func:`adaptive_threshold`,
  :func:`connected_components`, :func:`largest_component`
- shape: :func:`shape_features`, :func:`region_properties` (contour and the 7 features)
- centroids: :func:`mask_centroid`, :func:`target_centroid`, :func:`observations_from_masks`
- the positioning chains: :func:`segment_target`, :func:`soft_target_weights`, :func:`preprocess_gray`,
  :func:`color_mask`, :func:`batch_box`
- modules: :class:`MotionDetector`, :class:`TargetSegmenter`, :class:`ShapeFeatures`
"""

from dkpos.vision.centroid import bounding_box, mask_centroid, observations_from_masks, target_centroid
from dkpos.vision.color import to_gray
from dkpos.vision.components import component_touching, connected_components, largest_component, soft_component_weights
from dkpos.vision.config import MotionConfig, SegmentConfig, VisionConfig
from dkpos.vision.filters import canny, fuse_edges, median_blur, sobel
from dkpos.vision.modules import MotionDetector, ShapeFeatures, TargetSegmenter
from dkpos.vision.morphology import closing, dilate, erode, morphology, opening
from dkpos.vision.motion import frame_difference_mask, motion_masks, three_frame_difference
from dkpos.vision.segment import adaptive_threshold, otsu_threshold, threshold
from dkpos.vision.shape import FEATURE_NAMES, RegionProperties, region_properties, shape_features
from dkpos.vision.target import batch_box, color_mask, preprocess_gray, segment_target, soft_target_weights

__all__ = [
    "to_gray",
    "median_blur",
    "sobel",
    "canny",
    "fuse_edges",
    "three_frame_difference",
    "motion_masks",
    "frame_difference_mask",
    "erode",
    "dilate",
    "opening",
    "closing",
    "morphology",
    "threshold",
    "otsu_threshold",
    "adaptive_threshold",
    "connected_components",
    "largest_component",
    "component_touching",
    "soft_component_weights",
    "segment_target",
    "soft_target_weights",
    "preprocess_gray",
    "color_mask",
    "batch_box",
    "bounding_box",
    "mask_centroid",
    "target_centroid",
    "observations_from_masks",
    "shape_features",
    "region_properties",
    "RegionProperties",
    "FEATURE_NAMES",
    "MotionDetector",
    "TargetSegmenter",
    "ShapeFeatures",
    "MotionConfig",
    "SegmentConfig",
    "VisionConfig",
]
