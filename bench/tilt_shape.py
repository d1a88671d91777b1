"""Shape error of `rig reconstruct` outputs against the simulator's hidden physics, per stack: the
figures of issue 14's acceptance (tests/rig/devices/calibration/test_calibration_acceptance.py
asserts them; this prints them).

    PYTHONPATH=. python bench/tilt_shape.py RIG.yaml STACK_DIR...

RIG.yaml is the rig file the stacks were captured with (its `sim` section holds the hidden
parameters); each STACK_DIR has its `reconstruction/` beside the manifest.
"""

import logging
import pathlib
import sys

# bench/capture.py is named like the `capture` package: keep this folder off the import path.
sys.path[:] = [p for p in sys.path if pathlib.Path(p or ".").resolve() != pathlib.Path(__file__).resolve().parent]
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests" / "rig" / "devices" / "calibration"))
import numpy as np  # noqa: E402
import test_calibration_acceptance as acceptance  # noqa: E402 - the test's measurement, reused

from rig.devices.config import load_rig_config  # noqa: E402


def main() -> None:
    logging.basicConfig(level=logging.ERROR)
    cfg = load_rig_config(sys.argv[1])
    for stack in map(pathlib.Path, sys.argv[2:]):
        e = acceptance.shape_errors_m(cfg, stack, stack / "reconstruction")
        print(f"{stack.name}: {len(e)} registered, shape error median {1000 * np.median(e):.3f} mm, "
              f"p90 {1000 * np.percentile(e, 90):.3f} mm, max {1000 * e.max():.3f} mm", flush=True)


if __name__ == "__main__":
    main()
