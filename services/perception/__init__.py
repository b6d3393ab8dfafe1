"""Perception: rock classification (the paper's gamma) and its inverse map gamma^-1.

The runtime, which knows nothing of training and never imports the simulator: `model` (what
every classifier provides: classes, preprocessing, `Prediction`), `rockseg` (the segmentation
model that ships) and `rocknet` (the earlier CNN), `registry` (the models by name, their
weights and metadata checks), `localise` (rock pixel -> terrain point) and `service`, the thin
async shell. Training, the rendered dataset and the held-out evaluation live in `training`,
which imports the runtime, never the reverse.
"""
