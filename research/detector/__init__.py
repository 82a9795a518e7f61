"""The detector's research tools: rendered data set, CNN training, oracle calibration, evaluation, MOT."""
