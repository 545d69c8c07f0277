"""The companion computer's fixed-rate loop: camera -> segmentation -> estimator -> LQD -> MAVLink."""
