"""dkpos.kinematics"""
