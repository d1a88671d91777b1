# Colour profiles of grass species: what properly cut grass looks like, per colour model.
# `rig analyze grass RECON --profile NAME` picks one (default: `default`); another file can be
# given with --profiles FILE. Keys are checked: a misspelt key is an error naming file and line.
#
# rgb: the survey paper's filter, a range around `reference` (RAL 6010 grass green = (72, 111, 56)
#   in the paper). space: chromaticity (default) compares r = R/(R+G+B) and g = G/(R+G+B) with the
#   reference's within `chromaticity_tolerance`, so brightness (sun, shade, the dark side of a
#   blade) does not change the verdict; space: rgb is the paper's literal box, each of R, G, B
#   within `tolerance` levels. Fit a lawn's range from photos of cut and of long grass with
#   `rig analyze grass-profile --cut PHOTO ... --long PHOTO ...` (prints the block).
# hsv: the variant the paper's conclusion asks for (brightness was not accounted for): hue and
#   saturation bands, and a wide value band so that sun and shade do not change the verdict.
# vegetation_exg_min: points with excess green (2g - r - b) at least this count as grass, the
#   denominator of the percentage (paths, soil and structures are left out).
profiles:
  default:
    description: RAL 6010 grass green, the survey paper's example species
    vegetation_exg_min: 0.05
    rgb:
      # about a 10-level change of one channel at RAL 6010's brightness (no labelled sample)
      reference: [72, 111, 56]
      space: chromaticity
      chromaticity_tolerance: [0.03, 0.03]
    hsv:
      hue_deg: [80.0, 128.0]
      saturation: [0.30, 0.85]
      value: [0.12, 0.95]
  ryegrass_dark:
    description: a darker perennial ryegrass lawn, cut to 3 cm
    vegetation_exg_min: 0.05
    rgb:
      reference: [52, 92, 44]
      space: rgb
      tolerance: [25, 28, 25]
    hsv:
      hue_deg: [95.0, 125.0]
      saturation: [0.35, 0.90]
      value: [0.10, 0.90]
  sim_field:
    description: the simulated vehicle's field (missions/sim_field.py), mown near RAL 6010 at hue 102 deg, long grass lighter and yellower at hue 78 deg
    vegetation_exg_min: 0.05
    rgb:
      # fitted (tests/rig/analysis/test_grass_profile_fit.py): `rig analyze grass-profile` on the
      # photos of two calibration flights, over an all-mown and an all-long field of their own
      # seeds, coverage 0.99; the range takes in under 1 % of the long sample's keypoints
      reference: [72, 111, 56]
      space: chromaticity
      chromaticity_tolerance: [0.0272, 0.0556]
    hsv:
      # the hue boundary halfway between the two greens; saturation and value as the default
      hue_deg: [90.0, 128.0]
      saturation: [0.30, 0.85]
      value: [0.12, 0.95]
