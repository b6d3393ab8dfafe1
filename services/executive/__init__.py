"""Executive: enforces the nested coarse/fine schedule of BL-ETO (paper Algorithm 1).

Pure logic: `schedule` (the `Mission` loop) over the small `rover.Rover` interface (testable
with in-memory fakes), one camera method per module in `methods`; `service` is the thin
async shell that implements `Rover` over the bus.
"""
