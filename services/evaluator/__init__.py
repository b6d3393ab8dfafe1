"""Mission evaluator: the only reader of ground truth (`services.evaluator.service`).

Pure logic: `services.evaluator.scoring` (rocks found, false detections, path length, image
label accuracy), `services.evaluator.metrics` (metrics over mission time: imaged ground,
regions' coverage, realised ergodic metric) and `services.evaluator.figures` (Fig. 4-style
maps and series plots with matplotlib, redrawable from a run's files).
"""
