"""The reconstruction's settings, grouped by stage: `PipelineConfig` holds one config per stage,
each defined (with its defaults) by the module that runs the stage, so that every default has
one source. Why the defaults are what they are is measured in bench/RESULTS.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from reconstruct.bundle import BundleConfig
from reconstruct.errors import InputError
from reconstruct.features import SiftConfig
from reconstruct.focal import SelfCalibrationConfig
from reconstruct.image_size import DEFAULT_MAX_IMAGE_PX
from reconstruct.incremental import IncrementalConfig
from reconstruct.klt_front_end import KltFrontEndConfig
from reconstruct.matching import RatioTestConfig
from reconstruct.pairs import PairingConfig
from reconstruct.prior_backend import PriorBackEndConfig
from reconstruct.feature_store import StoreConfig
from reconstruct.texture_filter import TextureFilterConfig
from reconstruct.triangulate import TriangulationConfig
from reconstruct.two_view import TwoSetRansacConfig

FRONT_ENDS = ("sift", "klt")


@dataclass(frozen=True, slots=True)
class ImagesConfig:
    """Stage 1, per image: decoding, SIFT and the DBSCAN repeated-texture filter.

    max_image_px: downscale so that max(w, h) <= this (None: full size); the default keeps a
        12 MP photo within a 2 GB board's memory.
    sift: contrast threshold 0.02 (COLMAP's default peak threshold in OpenCV's units: about
        twice the features of OpenCV's 0.04, and more accurate poses).
    texture_filter: the DBSCAN pre-filter (None disables it).
    texture_filter_without_priors: also run it on datasets without pose priors. Off by default:
        there the pairs are exhaustive and the incremental engine re-verifies every match against
        the registered cameras, and on facades the filter costs accuracy.
    """

    max_image_px: int | None = DEFAULT_MAX_IMAGE_PX
    sift: SiftConfig = SiftConfig(max_features=8000, contrast_threshold=0.02)
    texture_filter: TextureFilterConfig | None = TextureFilterConfig()
    texture_filter_without_priors: bool = False

    def __post_init__(self) -> None:
        if self.max_image_px is not None and self.max_image_px < 1:
            raise InputError(f"ImagesConfig.max_image_px must be >= 1 or None (full size), got {self.max_image_px}")


@dataclass(frozen=True, slots=True)
class PipelineConfig:
    """All stages' settings.

    workers: processes for per-image and per-pair work (1 = serial, in this process).
    front_end: "sift" (the first paper's SIFT, ratio test and two-set RANSAC) or "klt" (the
        second paper's corners, KLT tracks, MSAC on F, E and cheirality, for image sequences:
        video frames, drone strips; `klt` holds its settings). Both feed the same back ends.
    images (1), pairing (2), ratio_test (3), self_calibration (4), ransac (5), then the back
        end (7): triangulation, bundle, priors (the pose-prior rounds) or incremental.
    calibrate: estimate focal and radial distortion in the bundle adjustment; None = when the
        intrinsics were estimated.
    write_outputs / plot: write the model and report (when an output folder is given) / the
        camera plot.
    store: the feature store's reuse and the front end's memory budget (SIFT route).
    """

    workers: int = 2
    front_end: Literal["sift", "klt"] = "sift"
    klt: KltFrontEndConfig = KltFrontEndConfig()
    images: ImagesConfig = ImagesConfig()
    pairing: PairingConfig = PairingConfig()
    ratio_test: RatioTestConfig = RatioTestConfig()
    self_calibration: SelfCalibrationConfig = SelfCalibrationConfig()
    ransac: TwoSetRansacConfig = TwoSetRansacConfig()
    triangulation: TriangulationConfig = TriangulationConfig()
    bundle: BundleConfig = BundleConfig()
    priors: PriorBackEndConfig = PriorBackEndConfig()
    incremental: IncrementalConfig = IncrementalConfig()
    calibrate: bool | None = None
    write_outputs: bool = True
    plot: bool = True
    store: StoreConfig = StoreConfig()

    def __post_init__(self) -> None:
        if self.workers < 1:
            raise InputError(f"PipelineConfig.workers must be >= 1, got {self.workers}")
        if self.front_end not in FRONT_ENDS:
            raise InputError(f"PipelineConfig.front_end must be one of {', '.join(FRONT_ENDS)}, got {self.front_end!r}")
