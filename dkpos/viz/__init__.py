"""dkpos.viz"""
