"""Offline training of the radar classifier: simulated dwells, randomised radars, ONNX export.

Kept out of the radar agent's package (``services/radar`` never imports the simulators):
:mod:`services.radar_training.radars` draws radar configurations, :mod:`.dataset` the
labelled dwells and their features, :mod:`.train` the model.
"""
