"""Executive: enforces the nested coarse/fine schedule of BL-ETO (paper Algorithm 1).

Pure logic lives in `schedule` (the `Mission` loop over a small `Rover` interface, testable with
in-memory fakes); `service` is the thin async shell that implements `Rover` over the bus.
"""
