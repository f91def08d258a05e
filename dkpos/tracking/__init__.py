"""dkpos.tracking"""
