"""edge/hand"""
