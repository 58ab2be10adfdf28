"""The vision stage (paper §4, docs/method.md §2): depth with per-pixel variance from the images and
the known ego-motion, Kalman-filtered over frames; odometry conditioning; the per-frame pipeline."""
