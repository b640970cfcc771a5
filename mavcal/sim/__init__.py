"""mavcal.sim: the virtual bench, a separate program on real ports (never imports the client side)."""
