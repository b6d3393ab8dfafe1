"""Perception: rock classification (the paper's gamma) and its inverse map gamma^-1.

Pure logic lives in `model` (the CNN, preprocessing, weights and their metadata), `localise`
(class activation map -> pixel -> terrain point), `dataset` (labelled views rendered by the
simulator), `train` and `evaluate` (CLIs); `service` is the thin async shell.
"""
