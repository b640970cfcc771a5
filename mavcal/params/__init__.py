"""mavcal.params"""
