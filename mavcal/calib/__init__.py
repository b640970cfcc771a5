"""mavcal.calib"""
