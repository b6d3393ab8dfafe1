"""Mission evaluator: the only reader of ground truth (`services.evaluator.service`).

Pure logic: `services.evaluator.scoring` (rocks found, false detections, path length, image
label accuracy) and `services.evaluator.figures` (Fig. 4-style PNGs, OpenCV only).
"""
