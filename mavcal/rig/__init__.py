"""mavcal.rig"""
