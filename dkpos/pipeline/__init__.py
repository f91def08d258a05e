"""dkpos.pipeline"""
