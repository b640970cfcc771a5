"""The conventions of DESIGN.md §3, written once: frames, units, the sensor model.

Every room imports these instead of restating a sign or a unit. The virtual bench (mavcal.sim)
may import them too: they are physics and wire units, not client internals.
"""
