"""How many SIFT extractions the front end runs at once: as many as the workers, while their
estimated working sets fit in the memory budget beside this process and the idle workers."""

from __future__ import annotations

import logging
from collections.abc import Sequence

from reconstruct.inputs import downscale_factor
from reconstruct.store_tasks import rss_mb
from reconstruct.types import ViewInput
from rig.core.images import image_size_px

logger = logging.getLogger(__name__)

#: Peak bytes of SIFT per decoded pixel (OpenCV's pyramid over the doubled first octave), measured
#: with `reconstruct.features.detect_sift` at 640x480 to 2000x1500 (bench/RESULTS.md).
SIFT_BYTES_PER_PX = 200
#: Resident memory of an idle worker process (the forkserver's imports), MB.
WORKER_BASE_MB = 100.0


def extractions_at_once(views: Sequence[ViewInput], max_image_px: int | None, memory_budget_mb: float,
                        workers: int) -> int:
    """1 .. `workers` extractions of `views` (downscaled to `max_image_px`, None: full size) whose
    working sets, sized by the largest image, fit in `memory_budget_mb` with the workers' base."""
    workers = max(1, workers)
    largest = 0.0
    for view in views:
        size = image_size_px(view.path) or (max_image_px or 4000, max_image_px or 3000)
        s = downscale_factor(size[0], size[1], max_image_px) if min(size) >= 16 else 1.0
        largest = max(largest, size[0] * size[1] * s * s)
    per_image_mb = SIFT_BYTES_PER_PX * largest / 1e6
    free_mb = memory_budget_mb - rss_mb() - workers * WORKER_BASE_MB
    fit = int(free_mb // per_image_mb) if per_image_mb > 0 else workers
    if fit < workers:
        logger.info("memory budget %.0f MB: %d extraction(s) at once (about %.0f MB each)",
                    memory_budget_mb, max(1, fit), per_image_mb)
    return max(1, min(workers, fit))
