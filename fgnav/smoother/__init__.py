"""GTSAM factor-graph smoother: batch, iSAM2 and fixed-lag."""
