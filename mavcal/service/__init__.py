"""mavcal.service"""
