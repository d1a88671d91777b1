"""The analysis's YAML settings: values no colour can meet are errors naming file, key and line."""

from __future__ import annotations

import pytest

from rig.analysis.settings import grass_profile
from rig.core.errors import ConfigError


@pytest.mark.parametrize("value", [5, 2.0, -1.5])
def test_a_vegetation_threshold_no_excess_green_reaches_is_an_error(tmp_path, value):
    """At 5 every grass point but the cut ones was left out: a lawn 39 % cut read 100 %."""
    path = tmp_path / "grass.yaml"
    path.write_text(f"profiles:\n  lawn:\n    vegetation_exg_min: {value}\n")
    with pytest.raises(ConfigError, match=r"grass.yaml: profiles.lawn.*vegetation_exg_min must be in \[-1, 2\)"):
        grass_profile("lawn", path)


def test_the_shipped_profiles_and_a_usable_threshold_load(tmp_path):
    assert grass_profile()[1].vegetation_exg_min == 0.05
    path = tmp_path / "grass.yaml"
    path.write_text("profiles:\n  lawn:\n    vegetation_exg_min: 0.2\n")
    assert grass_profile(None, path)[1].vegetation_exg_min == 0.2
