"""edge/sim"""
