"""dkpos.io"""
