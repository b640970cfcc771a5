"""Fleets: the manifest, the batch runner that repeats the single session per vehicle, the results store
and its reports. Builds on mavcal.service (the session); nothing in mavcal.service imports it."""
