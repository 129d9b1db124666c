# Thresholds for `replay --expect` (uncal_localizer/tools/expectations.py): the regression bags of
# test/data with the margins `make test` holds them to (about twice the measured errors).
# Every entry that matches a bag is checked; a bag that misses one makes replay exit 1.
defaults:
  max_gross_errors: 0          # no estimate off by more than 0.5 m or 5 deg
  allow_recovered: false       # a bag cut short is a failed recording here
  max_position_nees_mean: 6.0  # honest: 3 (measured 2.0-2.9 on these bags)
  max_position_nees_above: 0.02  # NEES > 16.27 (chi2_3 99.9 %); honest 0.1 %, measured 0
bags:
  smooth_zoom:
    min_availability: 0.95
    max_position_median_m: 0.04
    max_position_p95_m: 0.15
    max_rotation_median_deg: 0.45
    max_rotation_p95_deg: 1.0
  distorted_zoom:             # k1 follows the zoom; distortion auto (the default)
    min_availability: 0.95
    max_position_median_m: 0.05
    max_position_p95_m: 0.22
    max_rotation_median_deg: 0.5
    max_rotation_p95_deg: 1.1
  dropouts:
    min_availability: 0.75     # frames without detections, on purpose
    max_position_median_m: 0.045
    max_position_p95_m: 0.13
    max_rotation_median_deg: 0.4
    max_rotation_p95_deg: 1.2
  ceiling:
    min_availability: 0.93
    max_position_median_m: 0.02
    max_position_p95_m: 0.05
    max_rotation_median_deg: 0.3
    max_rotation_p95_deg: 0.6
  ground_robot:
    min_availability: 0.8
    max_position_median_m: 0.04
    max_position_p95_m: 0.25
    max_rotation_median_deg: 0.5
    max_rotation_p95_deg: 1.3
  anonymous_zoom:             # half the landmarks without ids (20 % missed, 20 % clutter)
    min_availability: 0.93
    max_position_median_m: 0.025
    max_position_p95_m: 0.09
    max_rotation_median_deg: 0.22
    max_rotation_p95_deg: 0.55
    min_association_correct: 0.995
    min_association_recall: 0.8
