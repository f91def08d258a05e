"""dkpos.sim"""
