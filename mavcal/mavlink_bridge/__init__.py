"""mavcal.mavlink_bridge"""
