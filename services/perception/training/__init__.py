"""Training of the rock classifiers, their dataset and their held-out evaluation.

`dataset` renders labelled views with the simulator, `fit` is the epoch loop both models train
with, `rocknet` and `rockseg` their losses (and RockSeg's count calibration), `train` and
`evaluate` the CLIs (``python -m services.perception.training {train,evaluate}``). Imports the
runtime (`services.perception`); the runtime never imports this package.
"""
