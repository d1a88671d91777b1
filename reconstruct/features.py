"""SIFT keypoints and descriptors of one image (the first paper's feature front end).

`detect_sift(image_bgr, config, mask)` wraps `cv2.SIFT_create` and returns `Features`:
positions in pixels (OpenCV convention, pixel centres at integer coordinates), float32
descriptors (plain SIFT as OpenCV computes it, or RootSIFT) and the RGB colour of the pixel under
each keypoint. Pure image processing, no I/O.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from reconstruct.errors import InputError
from reconstruct.types import Features

logger = logging.getLogger(__name__)

DESCRIPTOR_SIZE = 128


@dataclass(frozen=True, slots=True)
class SiftConfig:
    """SIFT detector settings (defaults are OpenCV's / Lowe's).

    max_features: keep at most this many keypoints, strongest first (0 = no limit).
    n_octave_layers, contrast_threshold, edge_threshold, sigma: passed to `cv2.SIFT_create`.
    root_sift: replace each descriptor d by sqrt(d / |d|_1) (Arandjelovic & Zisserman 2012);
        RootSIFT descriptors have unit L2 norm.
    precise_upscale: OpenCV's `enable_precise_upscale`: the doubled first octave maps pixel x
        to 2x exactly; without it (OpenCV's default) every keypoint is shifted by a quarter pixel
        to the bottom right, the same in every image, which a pinhole model absorbs into the
        principal point. Off by default: on the simulated lettuce pairs its sharper first octave
        gives more look-alike leaf features and the unguided two-set RANSAC loses the pose
        (tests/reconstruct/test_two_view.py); on fountain-P11 it gives 3.0 instead of 3.4 mm,
        on herz-jesus-P8 4.5 instead of 3.5 mm.
    """

    max_features: int = 0
    n_octave_layers: int = 3
    contrast_threshold: float = 0.04
    edge_threshold: float = 10.0
    sigma: float = 1.6
    root_sift: bool = False
    precise_upscale: bool = False

    def __post_init__(self) -> None:
        if self.max_features < 0:
            raise ValueError(f"SiftConfig.max_features must be >= 0, got {self.max_features}")
        if self.n_octave_layers < 1:
            raise ValueError(f"SiftConfig.n_octave_layers must be >= 1, got {self.n_octave_layers}")
        if self.contrast_threshold <= 0 or self.edge_threshold <= 0 or self.sigma <= 0:
            raise ValueError(
                "SiftConfig thresholds and sigma must be > 0, got "
                f"contrast={self.contrast_threshold}, edge={self.edge_threshold}, sigma={self.sigma}"
            )


def empty_features(descriptor_size: int = DESCRIPTOR_SIZE) -> Features:
    """A feature set with no features: shapes (0, 2), (0, D), (0, 3)."""
    return Features(
        np.zeros((0, 2), np.float64),
        np.zeros((0, descriptor_size), np.float32),
        np.zeros((0, 3), np.uint8),
    )


def to_gray(image: np.ndarray, where: str = "image") -> np.ndarray:
    """(H, W) uint8 grey image from an (H, W) grey or (H, W, 3) BGR uint8 image."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise InputError(f"{where} must be a uint8 numpy array, got "
                         f"{getattr(image, 'dtype', type(image).__name__)}")
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    raise InputError(f"{where} must have shape (H, W) or (H, W, 3), got {image.shape}")


def sample_colors_rgb(image: np.ndarray, points_px: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 RGB colour of the pixel nearest each (N, 2) position (clamped to the image)."""
    h, w = image.shape[:2]
    if points_px.shape[0] == 0:
        return np.zeros((0, 3), np.uint8)
    cols = np.clip(np.rint(points_px[:, 0]).astype(np.int64), 0, w - 1)
    rows = np.clip(np.rint(points_px[:, 1]).astype(np.int64), 0, h - 1)
    if image.ndim == 2:
        grey = image[rows, cols]
        return np.repeat(grey[:, None], 3, axis=1).astype(np.uint8)
    return image[rows, cols][:, ::-1].astype(np.uint8).copy()


def root_sift(descriptors: np.ndarray) -> np.ndarray:
    """RootSIFT: L1-normalise each row, then take the element-wise square root (float32)."""
    d = descriptors.astype(np.float64)
    l1 = np.abs(d).sum(axis=1, keepdims=True)
    l1[l1 == 0] = 1.0
    return np.sqrt(np.abs(d) / l1).astype(np.float32)


def detect_sift(image_bgr: np.ndarray, config: SiftConfig = SiftConfig(),
                mask: np.ndarray | None = None) -> Features:
    """Detect SIFT keypoints in an (H, W, 3) BGR or (H, W) grey uint8 image.

    mask: optional (H, W) uint8/bool array; features are only detected where it is non-zero.
    Returns Features with points_px (N, 2) float64, descriptors (N, 128) float32 and colours
    (N, 3) uint8 RGB; with no keypoint the shapes are (0, 2), (0, 128), (0, 3).
    """
    gray = to_gray(image_bgr, "image_bgr")
    if mask is not None:
        if mask.shape != gray.shape:
            raise InputError(f"mask shape {mask.shape} does not match image shape {gray.shape}")
        mask = (np.asarray(mask) != 0).astype(np.uint8) * 255
    sift = cv2.SIFT_create(
        nfeatures=config.max_features,
        nOctaveLayers=config.n_octave_layers,
        contrastThreshold=config.contrast_threshold,
        edgeThreshold=config.edge_threshold,
        sigma=config.sigma,
        enable_precise_upscale=config.precise_upscale,
    )
    keypoints, descriptors = sift.detectAndCompute(gray, mask)
    if descriptors is None or len(keypoints) == 0:
        logger.debug("no SIFT keypoint in a %dx%d image", gray.shape[1], gray.shape[0])
        return empty_features()
    if config.max_features and len(keypoints) > config.max_features:
        # OpenCV may keep ties beyond nfeatures; keep the strongest responses exactly.
        order = np.argsort([-kp.response for kp in keypoints], kind="stable")[: config.max_features]
        keypoints = [keypoints[i] for i in order]
        descriptors = descriptors[order]
    points = np.array([kp.pt for kp in keypoints], dtype=np.float64).reshape(-1, 2)
    descriptors = np.ascontiguousarray(descriptors, dtype=np.float32)
    if config.root_sift:
        descriptors = root_sift(descriptors)
    return Features(points, descriptors, sample_colors_rgb(image_bgr, points))
