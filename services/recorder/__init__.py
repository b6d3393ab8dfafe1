"""Mission recorder: every published key into ``<out>/mission.mcap`` (`services.recorder.service`).

Pure logic: `services.recorder.recording` (raw msgpack channels with their JSON Schemas, the
Foxglove viewer channels, file metadata), `services.recorder.views` (our contracts as Foxglove
messages) and `services.recorder.logs` (the services' log files as log records).
"""
