# The first paper's run: stacks every 15 degrees around the plant, each stack five small-baseline
# shots at different heights and tilts, every stack taken bottom to top.
name: circle15deg
description: stacks every 15 deg around the plant, 5 shots per stack, each stack bottom to top
pattern: circle
sector_deg: 15
radius_m: 0.30
shots:   # [camera height above the plant base, aim height above the plant base], metres
  - [0.10, 0.06]
  - [0.14, 0.05]
  - [0.18, 0.04]
  - [0.22, 0.03]
  - [0.26, 0.02]
