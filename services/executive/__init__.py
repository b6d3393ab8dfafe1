"""Executive: enforces the nested coarse/fine schedule of BL-ETO (paper Algorithm 1).

Pure logic: `schedule` (the `Mission` loop) over the small `rover.Rover` interface (testable
with in-memory fakes), its parameters in `config`, one camera method per module in `methods`
(which sees one sweep through `sweep_context`, never the schedule); `service` is the thin
async shell that implements `Rover` over the bus.
"""
