"""Pre-processing, target trackers, optical flow, pose-change estimators."""
