"""dkpos.recognition"""
