"""The ground station: ``python -m services.ground`` (`services.ground.service.GroundService`).

Uplinks the science prior and logs what the rover downlinks, through the Earth-Mars link (its
own service, `services.link`). Pure logic: `services.ground.station` (prior, ledger); the
shell: `services.ground.service`.
"""
