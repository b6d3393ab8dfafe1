"""The Earth-Mars link: ``python -m services.link`` (`services.link.service.LinkService`).

Relays ``ground/<id>/uplink/**`` -> ``rover/<id>/uplink/**`` and ``rover/<id>/downlink/**`` ->
``ground/<id>/received/**`` one light time later, in mission time. Pure logic:
`services.link.lighttime` (the delay queue); the shell: `services.link.service`. The ground
station at the other end is `services.ground`.
"""
