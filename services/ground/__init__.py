"""Ground segment: the ground station and the Earth-Mars link, two services.

- ``python -m services.ground``       ground station (`services.ground.service.GroundService`):
  uplinks the science prior, logs downlinked status and detections.
- ``python -m services.ground.link``  the link (`services.ground.service.LinkService`): relays
  ``ground/<id>/uplink/**`` -> ``rover/<id>/uplink/**`` and ``rover/<id>/downlink/**`` ->
  ``ground/<id>/received/**`` one light time later, in mission time.

Pure logic: `services.ground.lighttime` (the delay queue), `services.ground.station` (prior,
ledger). Both shells live in `services.ground.service` (where the wiring check finds them).
"""
