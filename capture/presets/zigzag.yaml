# The same coverage as circle15deg, ordered as the first paper recommends: stacks taken alternately
# bottom-to-top and top-to-bottom, so consecutive shots are always neighbours (no sudden large
# pose changes).
name: zigzag
description: circle15deg coverage, stacks alternately bottom-up and top-down (no large pose jumps)
pattern: zigzag
sector_deg: 15
radius_m: 0.30
shots:   # [camera height above the plant base, aim height above the plant base], metres
  - [0.10, 0.06]
  - [0.14, 0.05]
  - [0.18, 0.04]
  - [0.22, 0.03]
  - [0.26, 0.02]
