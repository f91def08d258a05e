"""dkpos.vision"""
